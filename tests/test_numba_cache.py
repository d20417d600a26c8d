"""discard_stale_caches: a kernel group's numba cache goes when any source of the group changes."""

from __future__ import annotations

import sys

from torchrl_statebelief.pomdp.numba_cache import discard_stale_caches


def _package(tmp_path, monkeypatch):
    package = tmp_path / "kernelpkg"
    (package / "__pycache__").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "caller.py").write_text("def f():\n    return 1\n")
    (package / "callee.py").write_text("def g():\n    return 2\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "kernelpkg", raising=False)
    return package


def _cached(package):
    for suffix in ("nbi", "nbc"):
        (package / "__pycache__" / f"caller.f-1.py311.{suffix}").write_text("stale")
        (package / "__pycache__" / f"callee.g-1.py311.{suffix}").write_text("own")


def test_a_changed_callee_discards_the_callers_cache_only(tmp_path, monkeypatch):
    package = _package(tmp_path, monkeypatch)
    _cached(package)
    group = {"modules": ["kernelpkg.caller"], "depends_on": ["kernelpkg.callee"]}
    assert discard_stale_caches(group["modules"], depends_on=group["depends_on"])  # no stamp yet: discard
    assert sorted(p.name for p in (package / "__pycache__").glob("*.nb?")) == [
        "callee.g-1.py311.nbc",
        "callee.g-1.py311.nbi",
    ]
    _cached(package)
    assert not discard_stale_caches(group["modules"], depends_on=group["depends_on"])  # unchanged: kept
    assert len(list((package / "__pycache__").glob("caller.*.nb?"))) == 2
    (package / "callee.py").write_text("def g():\n    return 3\n")
    assert discard_stale_caches(group["modules"], depends_on=group["depends_on"])
    assert not list((package / "__pycache__").glob("caller.*.nb?"))
