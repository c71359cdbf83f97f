"""The public API: what ``deepmaxq`` exports, that it is documented, and that importing it is cheap.

``docs/api.md`` is checked against the code: every exported name is listed, every listed
entry exists, and the parameters each entry shows are those of the real signature.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

import deepmaxq

API_MD = Path(__file__).resolve().parent.parent / "docs" / "api.md"

# Public methods that still lack a docstring, in files whose owners add them (not this
# test's to fix). A method leaves this list when it gets one; nothing may join it.
UNDOCUMENTED_ELSEWHERE = {
    "MaxQQ.num_values", "MaxQQ.set_episode_state", "MaxQQ.state_dict", "MaxQQ.load_state_dict",
    "NeuralMaxQ.load_state_dict", "FeatureMap.check", "FeatureMap.describe",
}


def own_doc(obj) -> str:
    """The object's own docstring: not inherited, not the one ``dataclass`` writes."""
    doc = (obj.__doc__ or "").strip()
    if dataclasses.is_dataclass(obj) and doc.startswith(f"{obj.__name__}("):
        return ""
    return doc


def public_methods(cls):
    """(name, function) for the public methods and properties ``cls`` defines itself."""
    for name, member in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(member, property):
            yield name, member.fget
        elif isinstance(member, (classmethod, staticmethod)):
            yield name, member.__func__
        elif inspect.isfunction(member) and not any(
            f.name == name for f in (dataclasses.fields(cls) if dataclasses.is_dataclass(cls) else ())
        ):
            yield name, member


def test_all_names_resolve_and_nothing_else_is_offered():
    assert len(deepmaxq.__all__) == len(set(deepmaxq.__all__))
    for name in deepmaxq.__all__:
        assert getattr(deepmaxq, name) is not None
    assert set(deepmaxq.__all__) <= set(dir(deepmaxq))
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        deepmaxq.Nope  # noqa: B018


def test_exports_are_the_objects_their_modules_define():
    """``deepmaxq.X`` is the same object as its defining module's ``X`` (no copies, no wrappers)."""
    assert deepmaxq.Task is importlib.import_module("deepmaxq.hierarchy").Task
    assert deepmaxq.MaxQQ is importlib.import_module("deepmaxq.learners.maxq").MaxQQ
    assert deepmaxq.maxq_team is importlib.import_module("deepmaxq.learners.multi").maxq_team
    assert deepmaxq.train is importlib.import_module("deepmaxq.experiments.run").train
    assert deepmaxq.HierarchyError is importlib.import_module("deepmaxq.errors").HierarchyError


@pytest.mark.parametrize("name", deepmaxq.__all__)
def test_every_public_name_has_a_docstring(name):
    assert own_doc(getattr(deepmaxq, name)), f"deepmaxq.{name} has no docstring"


def test_every_public_method_has_a_docstring():
    missing = set()
    for name in deepmaxq.__all__:
        obj = getattr(deepmaxq, name)
        if not inspect.isclass(obj) or issubclass(obj, BaseException):
            continue
        for meth, fn in public_methods(obj):
            if not inspect.getdoc(fn):  # getdoc: an override may inherit its base's docstring
                missing.add(f"{name}.{meth}")
    assert missing <= UNDOCUMENTED_ELSEWHERE, f"undocumented: {sorted(missing - UNDOCUMENTED_ELSEWHERE)}"


def test_import_is_cheap():
    """``import deepmaxq`` loads neither torch nor the experiments layer; a torch-backed name
    loads torch only when asked for."""
    code = (
        "import sys, deepmaxq\n"
        "heavy = [m for m in ('torch', 'torchrl', 'pydantic', 'deepmaxq.experiments.run') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "deepmaxq.Task, deepmaxq.MaxQQ, deepmaxq.maxq_team\n"
        "assert 'torch' not in sys.modules\n"
        "deepmaxq.NeuralMaxQ\n"
        "assert 'torch' in sys.modules\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


# --------------------------------------------------------------------------- docs/api.md

ENTRY = re.compile(r"^- `([A-Za-z_][\w.]*)(\((.*?)\))?`", re.MULTILINE)
LITERAL = (int, float, str, bool, type(None), tuple)


def api_entries() -> list[tuple[str, str | None]]:
    """(dotted name, parameter text or None) of every ``- `name(...)` — ...`` line."""
    return [(m.group(1), m.group(3)) for m in ENTRY.finditer(API_MD.read_text())]


def resolve(path: str):
    """A ``deepmaxq.envs...`` path or a name relative to ``deepmaxq`` (``MaxQQ.act``)."""
    if path.startswith("deepmaxq."):
        parts = path.split(".")
        for i in range(len(parts), 1, -1):
            try:
                obj = importlib.import_module(".".join(parts[:i]))
            except ImportError:
                continue
            break
        rest = parts[i:]
    else:
        obj, rest = deepmaxq, path.split(".")
    for attr in rest:
        obj = getattr(obj, attr)
    return obj


def split_params(text: str) -> list[str]:
    """Top-level comma split of a parameter list (defaults may hold brackets)."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        depth += ch in "([{"
        depth -= ch in ")]}"
        cur += ch
    return [p for p in out + [cur.strip()] if p]


def documented_signature(text: str) -> list[tuple[str, str | None]]:
    """``"a, *, b=1"`` -> ``[("a", None), ("*", None), ("b", "1")]``."""
    out = []
    for p in split_params(text):
        name, _, default = p.partition("=")
        out.append((name.strip(), default.strip() if default else None))
    return out


def real_signature(obj) -> list[tuple[str, object]]:
    out, star = [], False
    for p in inspect.signature(obj).parameters.values():
        if p.name == "self":
            continue
        if p.kind is p.VAR_POSITIONAL:
            out.append(("*" + p.name, p.empty))
            star = True
        elif p.kind is p.VAR_KEYWORD:
            out.append(("**" + p.name, p.empty))
        else:
            if p.kind is p.KEYWORD_ONLY and not star:
                out.append(("*", p.empty))
                star = True
            out.append((p.name, p.default))
    return out


def test_every_public_name_is_in_the_api_reference():
    listed = {name.split(".")[0] for name, _ in api_entries() if not name.startswith("deepmaxq.")}
    assert set(deepmaxq.__all__) <= listed, f"not in docs/api.md: {sorted(set(deepmaxq.__all__) - listed)}"


def test_api_reference_entries_exist_and_show_the_real_parameters():
    entries = api_entries()
    assert len(entries) > 60
    for path, params in entries:
        obj = resolve(path)
        if params is None:
            continue
        doc, real = documented_signature(params), real_signature(obj)
        assert [n for n, _ in doc] == [n for n, _ in real], f"{path}: docs/api.md shows ({params})"
        for (name, shown), (_, default) in zip(doc, real):
            if name.startswith("*"):
                continue
            assert (shown is None) == (default is inspect.Parameter.empty), f"{path}: default of {name}"
            if isinstance(default, LITERAL):
                assert shown == repr(default), f"{path}: {name}={shown}, the code says {default!r}"
