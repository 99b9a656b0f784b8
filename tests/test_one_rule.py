"""One implementation of each shared rule (issue 10), held by an AST scan of the code:
the voting rule and softmax, job construction, onnxruntime sessions and their options, base
padding / the block split, and the list of mesh formats. A second copy anywhere fails here."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("remesh", "model_export", "service", "evaluation", "subdivnet", "benchmarks", "batch",
            "onnxsession")
FORMATS = {"obj", "off", "ply", "stl", "glb", "gltf"}


def _trees() -> dict[str, ast.AST]:
    return {str(p.relative_to(ROOT)): ast.parse(p.read_text(), filename=str(p))
            for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


TREES = _trees()


def _where(pred) -> list[str]:
    return sorted({path for path, tree in TREES.items() for node in ast.walk(tree) if pred(node)})


def _defines(name: str) -> list[str]:
    return _where(lambda n: isinstance(n, ast.FunctionDef | ast.ClassDef) and n.name == name)


def _calls(name: str) -> list[str]:
    def pred(n: ast.AST) -> bool:
        if not isinstance(n, ast.Call):
            return False
        f = n.func
        return (isinstance(f, ast.Name) and f.id == name) or (
            isinstance(f, ast.Attribute) and f.attr == name)
    return _where(pred)


def test_the_scan_reads_the_tree():
    assert len(TREES) > 60 and "service/jobs.py" in TREES


def test_one_voting_rule():
    assert _defines("vote") == ["remesh/metrics.py"]
    assert _defines("softmax") == ["remesh/metrics.py"]
    assert _defines("majority_vote") == []
    # training validation, offline evaluation and the service all call it
    assert {"model_export/train.py", "evaluation/evaluate.py", "service/answers.py"} <= set(
        _calls("vote"))


def test_one_job_factory():
    assert _calls("Job") == ["service/jobs.py"]


def test_one_session_factory_and_options():
    assert _calls("InferenceSession") == ["onnxsession/__init__.py"]
    assert _calls("SessionOptions") == ["onnxsession/__init__.py"]


def test_one_padding_and_block_split():
    assert _defines("pad_face_ids") == ["remesh/batching.py"]
    assert _defines("unpad_faces") == ["remesh/batching.py"]


def test_one_format_list():
    """Tuples / lists / sets of the mesh format names (with or without the dot) stand in
    ``remesh/io.py`` only."""
    def pred(n: ast.AST) -> bool:
        if not isinstance(n, ast.Tuple | ast.List | ast.Set):
            return False
        words = {e.value.lstrip(".") for e in n.elts
                 if isinstance(e, ast.Constant) and isinstance(e.value, str)}
        return len(words & FORMATS) >= 4
    assert _where(pred) == ["remesh/io.py"]


def test_the_report_schema_is_the_job_report():
    """The HTTP ``report`` (pydantic) and the worker's ``JobReport`` (dataclass) name the same
    fields, so no field is silently dropped from, or missing in, a response."""
    from dataclasses import fields

    from service.jobs import JobReport
    from service.schemas import Report

    assert list(Report.model_fields) == [f.name for f in fields(JobReport)]
