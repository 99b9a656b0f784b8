"""Offline evaluation of a served model on a labelled folder (``subdivnet evaluate``).

Outside the serving package: it runs the service's own job path (``service.jobs``) on every
shape and adds figures and plots (matplotlib, the ``evaluate`` extra), which the service image
does not need. Importing this package imports nothing heavy.
"""

__all__: list[str] = []
