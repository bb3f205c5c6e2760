"""The package outside the source tree: a wheel from another directory, numba optional,
no writable cache, the console script; and what the package declares: its metadata and
license, the pinned requirements split into running and testing, its citation."""

import email.parser
import os
import re
import subprocess
import sys
import sysconfig
import tomllib
import venv
import zipfile
from pathlib import Path

import pytest

import ehf

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
# Tools only the tests need (issue 23): what running needs must list none of them.
TEST_TOOLS = {"pytest", "playwright", "nbval", "setuptools"}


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


def test_the_wheel_declares_its_license_authors_and_a_description_that_stands_alone(wheel):
    """The metadata an index shows: the license (expression and file), the authors, the
    version of ehf/version.py, and a long description with no link relative to the
    repository (README.md's would break off it); the notebooks, not shipped, are said to be
    in a clone's notebooks/ folder."""
    names = zipfile.ZipFile(wheel).namelist()
    info = f"ehf-{ehf.__version__}.dist-info"
    meta = email.parser.Parser().parsestr(zipfile.ZipFile(wheel).read(f"{info}/METADATA")
                                          .decode("utf-8"))
    assert meta["Version"] == ehf.__version__
    assert meta["License-Expression"] == PYPROJECT["project"]["license"] == "BSD-3-Clause"
    assert meta.get_all("License-File") == ["LICENSE"]
    assert (zipfile.ZipFile(wheel).read(f"{info}/licenses/LICENSE").decode()
            == (REPO / "LICENSE").read_text())
    assert "BSD 3-Clause License" in (REPO / "LICENSE").read_text()
    assert meta["Author"] == "the ehf authors"
    assert "attitude estimation" in meta["Keywords"].split(",")
    assert "Programming Language :: Python :: 3.11" in meta.get_all("Classifier")
    assert not any(c.startswith("License ::") for c in meta.get_all("Classifier"))
    for url in meta.get_all("Project-URL") or []:
        assert re.search(r", https://", url), url
    description = meta.get_payload()
    assert meta["Description-Content-Type"] == "text/markdown" and "CBERS-2" in description
    targets = (re.findall(r"\]\(([^)]*)\)", description)
               + re.findall(r"""(?:src|href)=["']([^"']*)""", description))
    assert all(target.startswith("https://") for target in targets), targets
    shipped = any(name.endswith(".ipynb") for name in names)
    assert shipped or "`notebooks/` folder" in description


def normalized(name):
    """A distribution's name as pip compares it (PEP 503)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement(spec):
    """The distribution a requirement names: 'setuptools>=77' -> 'setuptools'."""
    return normalized(re.match(r"[A-Za-z0-9._-]+", spec).group())


def pins(path):
    """name -> version of a requirements file in which every line is a comment or a pin."""
    found = {}
    for line in (REPO / path).read_text().splitlines():
        if line and not line.startswith("#"):
            name, version = re.fullmatch(r"([A-Za-z0-9._-]+)==([0-9][^\s;#]*)", line).groups()
            found[normalized(name)] = version
    return found


def test_running_needs_no_test_tool_and_environment_txt_installs_both():
    """environment.txt, which the README's install command and .ci/run use, is the pinned
    runtime, the pinned test tools and the package; the runtime holds no test tool, and
    every dependency pyproject.toml declares is pinned, in the file of its use."""
    lines = [line for line in (REPO / "environment.txt").read_text().splitlines()
             if line and not line.startswith("#")]
    assert lines == ["-r requirements/run.txt", "-r requirements/test.txt", "-e ."]
    running, testing = pins("requirements/run.txt"), pins("requirements/test.txt")
    assert not running.keys() & TEST_TOOLS, sorted(running.keys() & TEST_TOOLS)
    assert TEST_TOOLS <= testing.keys() and not running.keys() & testing.keys()
    assert {"numpy", "sympy", "numba", "jupyterlab", "voila", "dask", "sphinx"} <= running.keys()
    project = PYPROJECT["project"]
    extras = project["optional-dependencies"]
    runtime = project["dependencies"] + [r for k, v in extras.items() if k != "test" for r in v]
    assert {requirement(r) for r in runtime} <= running.keys()
    # the test extra: every other extra, and exactly the tools requirements/test.txt pins
    assert {requirement(r) for r in extras["test"]} - {"ehf"} == testing.keys()
    (itself,) = [r for r in extras["test"] if r.startswith("ehf[")]
    assert set(itself[4:-1].split(",")) == set(extras) - {"test"}


def test_citation_cff_cites_this_version_and_the_paper():
    """CITATION.cff (Citation File Format 1.2.0) cites the workbook at this version and,
    under references, the paper it reproduces; the README points to it. PyYAML comes
    with dask and myst-parser, which requirements/run.txt pins."""
    import yaml

    text = (REPO / "CITATION.cff").read_text(encoding="utf-8")
    cff = yaml.safe_load(text)
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    assert {"message", "title", "authors"} <= cff.keys()
    assert re.search(r"^version: (\S+)$", text, re.M).group(1) == str(cff["version"])
    assert str(cff["version"]) == ehf.__version__
    assert cff["license"] == PYPROJECT["project"]["license"]
    (paper,) = [r for r in cff["references"]
                if "Estimação de Atitude e Bias de Giros" in r["title"]]
    assert paper["title"].startswith("O Filtro H∞ Estendido de Segunda Ordem")
    assert [a["family-names"] for a in paper["authors"]] == ["Silva", "Kuga", "Zanardi"]
    readme = (REPO / "README.md").read_text()
    assert "CITATION.cff" in readme[readme.index("## How to cite"):]


def test_what_a_wheel_build_leaves_in_the_checkout_is_ignored():
    """pip wheel (the fixture above) writes build/ and ehf.egg-info/ into the checkout, and
    python -m build writes dist/: git must not see them."""
    ignored = set((REPO / ".gitignore").read_text().splitlines())
    assert {"build/", "dist/", "*.egg-info/"} <= ignored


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
