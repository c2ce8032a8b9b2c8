"""First-run latency's facts: the compiled cache's key follows every source, imports stay lazy."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from nonholo.kernels import jit


def _tree(root: Path) -> None:
    (root / "sub").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "a.py").write_text("def f(x):\n    return 2 * x\n")
    (root / "sub" / "b.py").write_text("Y = 1\n")


def test_the_source_hash_changes_with_any_source_file_and_only_then(tmp_path) -> None:
    _tree(tmp_path)
    key = jit.source_hash(tmp_path, b"numba 1")
    assert jit.source_hash(tmp_path, b"numba 1") == key  # a pure function of the files
    (tmp_path / "notes.txt").write_text("not a source")
    assert jit.source_hash(tmp_path, b"numba 1") == key
    assert jit.source_hash(tmp_path, b"numba 2") != key  # another numba
    (tmp_path / "a.py").write_text("def f(x):\n    return 3 * x\n")  # a changed component
    changed = jit.source_hash(tmp_path, b"numba 1")
    assert changed != key
    (tmp_path / "sub" / "c.py").write_text("")  # an added file
    added = jit.source_hash(tmp_path, b"numba 1")
    assert added not in (key, changed)
    (tmp_path / "sub" / "c.py").rename(tmp_path / "sub" / "d.py")  # a renamed one
    assert jit.source_hash(tmp_path, b"numba 1") not in (key, changed, added)


def test_the_numba_cache_key_hashes_nonholos_sources_and_numbas_version() -> None:
    import numba

    root = Path(jit.__file__).resolve().parents[1]
    stamp = jit._numba_stamp()
    assert numba.__version__.encode() in stamp  # read without importing numba's metadata
    assert jit._source_key() == jit.source_hash(root, stamp)


def _modules_after(code: str) -> set[str]:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys\nprint('\\n'.join(sys.modules))"],
        check=True,
        capture_output=True,
        text=True,
        env=env,
    )
    return set(out.stdout.split())


@pytest.mark.slow
def test_loading_a_scenario_imports_neither_numba_nor_the_heavy_optional_libraries() -> None:
    mods = _modules_after(
        "import nonholo\nfrom nonholo.scenario import load_scenario\n"
        f"load_scenario({str(Path(__file__).parents[1] / 'scenarios' / 'robust_circle.toml')!r})"
    )
    assert "nonholo.scenario" in mods
    heavy = ("numba", "scipy.optimize", "scipy.linalg", "matplotlib", "sympy", "pandas", "tqdm")
    assert [m for m in heavy if m in mods] == []


@pytest.mark.slow
def test_garbage_left_at_exit_is_still_finalized_after_numba_was_loaded(tmp_path) -> None:
    # The exit hook (jit._exit_lightly) freezes the survivors of one last collection: an
    # object in a reference cycle that is garbage at exit must still be finalized.
    marker = tmp_path / "finalized.txt"
    code = (
        "import gc\nfrom nonholo.kernels import jit\njit.ensure_compiled()\ngc.disable()\n"
        "class Cycle:\n    def __del__(self):\n"
        f"        open({str(marker)!r}, 'w').write('done')\n"
        "c = Cycle()\nc.me = c\ndel c\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "NONHOLO_EXIT_GC"}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
    assert marker.read_text() == "done"


def test_numba_inlines_without_copying_the_fresh_callee_ir_and_results_hold(
    tmp_path, monkeypatch
) -> None:
    numba = jit.ensure_compiled()
    from numba.core import inline_closurecall as icc

    if not isinstance(icc.copy, jit._CopyForFreshIR):
        pytest.skip(f"numba {numba.__version__}'s inliner has another shape: left as it is")
    nested = [[1.0, 2.0], {"a": 3}]
    copied = icc.copy.deepcopy(nested)  # any other caller still gets a deep copy
    assert copied == nested and copied is not nested and copied[0] is not nested[0]
    # two inlined kernels (branches, a loop, one called twice) inside a third
    (tmp_path / "inline_kernels.py").write_text(
        "from nonholo.kernels.jit import kernel\n\n"
        "@kernel\ndef zigzag(a, k):\n    s = 0.0\n    for i in range(k):\n"
        "        if i % 2:\n            s += a * i\n        else:\n            s -= a\n    return s\n\n"
        "@kernel\ndef twice(a, k):\n    return zigzag(a, k) + zigzag(2.0 * a, k + 1)\n\n"
        "@kernel(inline='never')\ndef top(a, k):\n    return twice(a, k) - zigzag(a, 3)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    import inline_kernels

    def zigzag(a: float, k: int) -> float:
        return sum(a * i if i % 2 else -a for i in range(k))

    for a, k in ((1.5, 7), (-0.25, 10), (3.0, 0)):
        expected = zigzag(a, k) + zigzag(2.0 * a, k + 1) - zigzag(a, 3)
        assert inline_kernels.top(a, k) == expected
