"""The package outside the source tree: a wheel from another directory, numba optional,
no writable cache, the console script."""

import os
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def clean_env(**changes):
    """This environment without PYTHONPATH, which would put a checkout before the wheel."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(changes)
    return env


def run(args, cwd, env=None, check=True):
    out = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    if check and out.returncode != 0:
        raise AssertionError(f"{args} exited {out.returncode}\n{out.stdout}\n{out.stderr}")
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """A wheel built from this checkout, offline (no build isolation, no index)."""
    dist = tmp_path_factory.mktemp("dist")
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
         "--no-index", "-q", "-w", str(dist), str(REPO)], cwd=dist)
    (path,) = dist.glob("ehf-*.whl")
    return path


def test_the_wheel_carries_the_records_and_the_data_card(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    for name in ("cbers2_default.csv", "cbers2_stress.csv", "README.md"):
        assert f"ehf/records/{name}" in names
    assert "ehf/models/cbers2/_generated_derived_corrected.py" in names and "ehf/core/recursion.py" in names


@pytest.mark.slow
def test_wheel_installs_into_a_clean_venv_and_runs_compare_from_elsewhere(wheel, tmp_path):
    """pip install of the wheel (no network: dependencies come from the environment that
    runs this test), then the console script from an unrelated directory, on the shipped
    record."""
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    env = clean_env()
    # The dependencies of *this* environment (a venv, as on Debian, or not): its site
    # directories, after the new venv's own, so the wheel's ehf comes first. Not
    # system_site_packages, which would see the base interpreter's packages instead.
    inner = run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                cwd=tmp_path, env=env).stdout.strip()
    outer = {sysconfig.get_paths()[k] for k in ("purelib", "platlib")}
    Path(inner, "outer-environment.pth").write_text("\n".join(sorted(outer)) + "\n")
    run([str(python), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)],
        cwd=tmp_path, env=env)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = run([str(python), "-c", "import ehf, ehf.data as d; print(ehf.__file__); "
                 "print(d.shipped())"], cwd=elsewhere, env=env).stdout.split()
    assert all(str(env_dir) in w for w in where), where      # the wheel, not this checkout
    out = run([str(env_dir / "bin" / "ehf"), "compare", "--engine", "numpy", "--filters", "ekf",
               "--no-figures", "--quiet", "--out", "results"], cwd=elsewhere, env=env)
    assert "ekf    0.007474 0.005672 0.02792" in out.stdout
    assert (elsewhere / "results" / "metrics.csv").is_file()
    help_text = run([str(env_dir / "bin" / "ehf"), "--help"], cwd=elsewhere, env=env).stdout
    assert help_text.startswith("usage: ehf ")
    # the second spacecraft ships too: its declaration, its record and its card
    out = run([str(env_dir / "bin" / "ehf"), "compare", "--model", "smallsat", "--engine",
               "numpy", "--filters", "ekf", "--no-figures", "--quiet", "--out", "ss"],
              cwd=elsewhere, env=env)
    assert "RMSE against truth" in out.stdout and (elsewhere / "ss" / "metrics.csv").is_file()
    listed = run([str(env_dir / "bin" / "ehf"), "compare", "--model", "list"], cwd=elsewhere,
                 env=env).stdout
    assert all(name in listed for name in ("cbers2", "smallsat", "pendulum"))


def test_engine_numpy_never_imports_numba(tmp_path):
    code = ("import sys; from ehf.apps.cli import main; "
            "rc = main(['compare', '--engine', 'numpy', '--filters', 'ekf', '--no-figures', "
            "'--quiet', '--out', 'o']); print(rc, 'numba' in sys.modules)")
    out = run([sys.executable, "-c", code], cwd=tmp_path)
    assert out.stdout.split()[-2:] == ["0", "False"]


@pytest.mark.slow
def test_without_a_writable_cache_the_compiled_engine_runs_uncached_with_a_notice(tmp_path):
    """Root ignores write bits, so the cache directories are placed under a file."""
    env = dict(os.environ, XDG_CACHE_HOME="/proc/version/cache", HOME="/proc/version")
    env.pop("EHF_CACHE_DIR", None)
    env.pop("NUMBA_CACHE_DIR", None)
    code = ("import ehf.filters.fast as f; from ehf.runs import pipeline; from ehf.models.cbers2 import simulate; "
            "r = pipeline.run_arrays(pipeline.arrays(simulate.simulate(duration=30.0)), 'ekf', "
            "engine='numba'); print('cache', f.CACHE_DIR, r.x.shape, f.COMPILE_SECONDS)")
    out = run([sys.executable, "-c", code], cwd=tmp_path, env=env)
    *words, seconds = out.stdout.split()
    assert " ".join(words) == "cache None (61, 6)"
    assert out.stderr.strip() == ("ehf: note: no writable cache directory (set EHF_CACHE_DIR); "
                                  f"the compiled filters compile in every process (about "
                                  f"{seconds} s)")


def test_python_m_ehf_names_itself_in_its_usage(tmp_path):
    out = run([sys.executable, "-m", "ehf", "--help"], cwd=tmp_path)
    assert out.stdout.startswith("usage: python -m ehf ")


def test_stale_compiled_code_is_pruned_and_nothing_else(tmp_path):
    """Each edit or version compiles into a directory of its own: those unused for
    fast.STALE_DAYS go, the one in use, fresh ones and anything not ours stay."""
    import time

    from ehf.filters import fast

    def cache(name, age_days, files=("x.nbi", "x.nbc")):
        d = tmp_path / name
        (d / "sub").mkdir(parents=True)
        for f in files:
            (d / "sub" / f).write_bytes(b"")
        old = time.time() - age_days * 86400.0
        os.utime(d, (old, old))
        return d

    stale = [cache("numba-0123456789abcdef", 40), cache("ukf-fedcba9876543210", 31)]
    in_use = cache("numba-00000000000000aa", 90)
    fresh = cache("batch-00000000000000bb", 2)
    not_ours = [cache("numba-notahexdigest0", 40), cache("mekf-00000000000000cc", 40,
                                                        ("x.nbi", "notes.txt")),
                cache("baseline", 40)]
    removed = fast.prune_stale(tmp_path, keep=[in_use])
    assert sorted(removed) == sorted(stale)
    assert not any(d.exists() for d in stale)
    assert in_use.exists() and fresh.exists() and all(d.exists() for d in not_ours)
    assert fast.prune_stale(tmp_path / "absent") == []
