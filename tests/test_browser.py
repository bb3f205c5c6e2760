"""The explorer in a real (headless) Chromium, driven like a person: in JupyterLab, and
served as a web page by ``ehf explore`` (Voilà).

JupyterLab: started on 127.0.0.1 with a random port and token in a scratch copy of the
notebooks; the test opens ``03_explorer.ipynb``, runs the cells up to the explorer (not
the later ones, which kept a loaded machine's kernel busy), drags the γ slider twice
with the mouse, and checks that the figure and the RMSE / Eq. 15 readout changed each time
(and that Eq. 15 holds everywhere once γ is small). The served page: ``python -m ehf
explore`` on a free port with a token; the test moves γ and checks the same. Screenshots
go to ``test-artifacts/``. Servers are stopped in the fixtures' teardown, also when a test
fails; a server that does not come up within ``STARTUP_SECONDS`` fails the test with its
log, and an error in a notebook cell fails it at once with the error's text.

The tests that drive a browser need Debian's ``chromium`` (``/usr/bin/chromium``) and the
``playwright`` package; nothing is downloaded at test time. Without them those tests are
skipped with the reason, unless ``EHF_REQUIRE_BROWSER=1`` (set by ``.ci/run``), which turns
the skip into a failure. The servers' own checks need no browser and always run.
"""

import contextlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = os.environ.get("EHF_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
STARTUP_SECONDS = 90
RUN_SECONDS = int(os.environ.get("EHF_BROWSER_RUN_SECONDS", 240))         # first run of the notebook's cells, the kernel's numba cache included
UPDATE_SECONDS = 60        # one slider move: re-run and redraw


def _missing():
    if not Path(CHROMIUM).exists():
        return "Chromium not found (apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright not installed (pip install playwright)"
    return None


#: The tests that drive a browser: skipped, with the reason, where Chromium or playwright is
#: missing, unless EHF_REQUIRE_BROWSER=1 (then they fail, in _page). The others here (the
#: servers' own checks) need neither and always run.
needs_browser = pytest.mark.skipif(bool(_missing()) and os.environ.get("EHF_REQUIRE_BROWSER") != "1",
                                   reason=str(_missing()))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _check_importable(cwd):
    """The kernel runs in ``cwd``: build the explorer there once, headless, and fail at once
    with its error if that fails (e.g. an editable install that points at a deleted
    checkout), rather than after minutes of waiting for a figure that cannot come. This
    also compiles the filters into numba's on-disk cache, so the browser's wait is for
    the browser, whatever ran before."""
    probe = subprocess.run(
        [sys.executable, "-c", "import matplotlib; matplotlib.use('Agg'); "
                               "from ehf.apps.explorer import Explorer; Explorer()"],
        cwd=cwd, capture_output=True, text=True, timeout=RUN_SECONDS)
    if probe.returncode:
        pytest.fail(f"the explorer could not be built in {cwd} (as its kernel will): "
                    f"{probe.stderr.strip()[-2000:]}")


def start_lab(tmp_path, extra_args=(), startup_seconds=STARTUP_SECONDS):
    """Start JupyterLab on a scratch copy of the explorer notebook; return (process, url, token).

    Fails the calling test with the server's log if it exits or does not answer within
    ``startup_seconds``; the caller must stop the process (:func:`stop_lab`).
    """
    work = tmp_path / "notebooks"
    work.mkdir(exist_ok=True)
    shutil.copy(ROOT / "notebooks" / "03_explorer.ipynb", work)
    # No news feed or update check: no toast over the widget, and no request off the machine.
    settings = tmp_path / "settings" / "@jupyterlab" / "apputils-extension"
    settings.mkdir(parents=True, exist_ok=True)
    (settings / "notification.jupyterlab-settings").write_text(
        '{"fetchNews": "false", "checkForUpdates": false}')
    # Start the notebook's own kernel: without this JupyterLab sometimes asks with a
    # "Select Kernel" dialog, which then covers the Run menu (a flaky test, issue 13).
    tracker = tmp_path / "settings" / "@jupyterlab" / "notebook-extension"
    tracker.mkdir(parents=True, exist_ok=True)
    (tracker / "tracker.jupyterlab-settings").write_text('{"autoStartDefaultKernel": true}')
    port, token = _free_port(), secrets.token_hex(16)
    log_path = tmp_path / "jupyterlab.log"
    env = dict(os.environ, JUPYTER_CONFIG_DIR=str(tmp_path / "config"),
               JUPYTER_RUNTIME_DIR=str(tmp_path / "runtime"))
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "jupyterlab", "--no-browser", "--ip=127.0.0.1", f"--port={port}",
             f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={work}",
             "--ServerApp.port_retries=0", "--LabApp.news_url=", "--LabApp.extension_manager=readonly",
             f"--LabServerApp.workspaces_dir={tmp_path / 'workspaces'}",
             f"--LabServerApp.user_settings_dir={tmp_path / 'settings'}", *extra_args]
            + (["--allow-root"] if os.geteuid() == 0 else []),
            stdout=log, stderr=subprocess.STDOUT, env=env, cwd=work, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + startup_seconds
    while True:
        try:
            with urllib.request.urlopen(f"{url}/api/status?token={token}", timeout=2) as r:
                if r.status == 200:
                    return proc, url, token
        except OSError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_lab(proc)
            pytest.fail(f"JupyterLab did not come up on {url} within {startup_seconds} s "
                        f"(exit code {proc.poll()}); its log ends:\n{log_path.read_text()[-3000:]}")
        time.sleep(0.5)


def stop_lab(proc):
    """Stop the server and its kernels (its whole process group)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.fixture()
def lab(tmp_path):
    """A running JupyterLab; yields (url, token) and stops it afterwards, pass or fail."""
    _check_importable(tmp_path)
    proc, url, token = start_lab(tmp_path)
    try:
        yield url, token
    finally:
        stop_lab(proc)


def test_a_server_that_does_not_come_up_fails_fast_with_its_log(tmp_path):
    """Bounded wait, clear message, no leftover process: here the server cannot start."""
    start = time.monotonic()
    with pytest.raises(pytest.fail.Exception, match=r"did not come up .* its log ends") as info:
        start_lab(tmp_path, extra_args=["--ServerApp.root_dir=/nonexistent-ehf-dir"],
                  startup_seconds=60)
    assert time.monotonic() - start < 60
    assert "nonexistent-ehf-dir" in str(info.value)


def _plot_src(page):
    return page.locator(".jupyter-widgets img").first.get_attribute("src")


def _readout(page):
    return page.locator(".widget-htmlmath").first.inner_text()


def _wait_for_change(page, before_src, before_text, what):
    deadline = time.monotonic() + UPDATE_SECONDS
    while time.monotonic() < deadline:
        if _plot_src(page) != before_src and _readout(page) != before_text:
            return
        page.wait_for_timeout(250)
    pytest.fail(f"moving {what} did not change both the figure and the readout within "
                f"{UPDATE_SECONDS} s")


def _drag_slider_to(page, index, fraction):
    """Drag the index-th slider's handle to ``fraction`` of its track, as a person would."""
    slider = page.locator(".widget-slider").nth(index)
    slider.scroll_into_view_if_needed()
    track = slider.locator(".noUi-target").bounding_box()
    box = slider.locator(".noUi-handle").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    target = track["x"] + fraction * track["width"]
    page.mouse.move(x, y)
    page.mouse.down()
    for step in range(1, 11):
        page.mouse.move(x + (target - x) * step / 10, y)
    page.mouse.up()


def _accept_kernel_dialog(page):
    """Accept a "Select Kernel" dialog if one is open (the preferred kernel is preselected)."""
    dialog = page.locator(".jp-Dialog:has-text('Select Kernel')")
    if dialog.count() and dialog.first.is_visible():
        dialog.first.get_by_role("button", name="Select").click()
        dialog.first.wait_for(state="detached", timeout=10_000)


#: The explorer's notebook cell that follows the explorer: running every cell above it runs
#: the imports and the explorer and nothing after (the later cells, the atlas and the
#: η/ξ table, kept the kernel busy for minutes on a loaded machine, and a busy kernel
#: does not draw the widget).
AFTER_EXPLORER = "Without a kernel"


def _run_explorer_cells(page, tries=5):
    """Select the cell after the explorer and run Run > Run All Above Selected Cell from
    the menu, until a running cell ([*]) or the explorer's figure shows that execution
    started (the command is disabled for a moment while the kernel connects). The saved
    notebook's own prompts ([1], [2], ...) prove nothing."""
    started = (".jp-InputArea-prompt:text-matches('\\[\\*\\]'), "
               ".jupyter-widgets img")
    cell = page.locator(f".jp-Notebook .jp-Cell:has-text('{AFTER_EXPLORER}')").first
    for _ in range(tries):
        _accept_kernel_dialog(page)
        page.keyboard.press("Escape")                     # command mode: clicks select
        cell.click(position={"x": 8, "y": 8})
        page.get_by_role("menuitem", name="Run", exact=True).click()
        page.get_by_text("Run All Above Selected Cell", exact=True).click()
        try:
            page.locator(started).first.wait_for(timeout=10_000)
            return
        except Exception:
            page.keyboard.press("Escape")
    pytest.fail(f"Run All Above Selected Cell did not start the notebook after {tries} tries")


def _cell_errors(page):
    """The text of every error output shown in the notebook (a traceback in a cell)."""
    errors = page.locator(".jp-OutputArea-output[data-mime-type='application/vnd.jupyter.stderr'], "
                          ".jp-RenderedText[data-mime-type='application/vnd.jupyter.error']")
    return [errors.nth(i).inner_text()[-1500:] for i in range(errors.count())]


def _page_state(page):
    """What a person would see, for a failure message: kernel status, dialogs, prompts."""
    status = page.locator(".jp-Notebook-ExecutionIndicator")
    dialogs = page.locator(".jp-Dialog")
    prompts = page.locator(".jp-InputArea-prompt")
    return (f"kernel indicator: {status.first.get_attribute('data-status') if status.count() else None}; "
            f"dialogs: {[dialogs.nth(i).inner_text()[:200] for i in range(dialogs.count())]}; "
            f"prompts: {[prompts.nth(i).inner_text() for i in range(prompts.count())]}")


def _wait_for_explorer(page):
    """Wait until the explorer's figure shows, accepting a late "Select Kernel" dialog and
    running the cells again if nothing runs (no [*] prompt) for 30 s; fail at once with
    its text if a cell shows an error."""
    figure = page.locator(".jupyter-widgets img").first
    running = page.locator(".jp-InputArea-prompt:text-matches('\\[\\*\\]')")
    deadline = time.monotonic() + RUN_SECONDS
    idle_since = time.monotonic()
    while time.monotonic() < deadline:
        if figure.count() and figure.is_visible():
            return
        errors = _cell_errors(page)
        if errors:
            pytest.fail("a cell of the explorer notebook failed:\n" + "\n---\n".join(errors))
        _accept_kernel_dialog(page)
        if running.count():
            idle_since = time.monotonic()
        elif time.monotonic() - idle_since > 30:
            _run_explorer_cells(page)
            idle_since = time.monotonic()
        page.wait_for_timeout(500)
    pytest.fail(f"the explorer's figure did not appear within {RUN_SECONDS} s ({_page_state(page)})")


@contextlib.contextmanager
def _page(name, height):
    """A page in Debian's Chromium, headless, with no connection off the machine; a
    full-page screenshot ``test-artifacts/<name>-failure-*.png`` if the test fails."""
    missing = _missing()
    if missing:
        pytest.fail(f"EHF_REQUIRE_BROWSER=1 but {missing}")
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=CHROMIUM, headless=True,
            args=["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync"])
        page = browser.new_page(viewport={"width": 1400, "height": height})
        try:
            yield page
        except BaseException:
            page.screenshot(path=ARTIFACTS / f"{name}-failure-{time.strftime('%H%M%S')}.png",
                            full_page=True)
            raise
        finally:
            browser.close()


@needs_browser
def test_explorer_sliders_redraw_in_jupyterlab(lab):
    url, token = lab
    ARTIFACTS.mkdir(exist_ok=True)
    for old in ARTIFACTS.glob("explorer-*.png"):      # only this run's screenshots remain
        if not old.name.startswith("explorer-failure-"):
            old.unlink()
    with _page("explorer", 1000) as page:
        page.goto(f"{url}/lab/tree/03_explorer.ipynb?token={token}")
        page.locator(".jp-Notebook").wait_for(timeout=STARTUP_SECONDS * 1000)
        page.locator(".jp-Notebook-ExecutionIndicator[data-status='idle']").wait_for(
            timeout=STARTUP_SECONDS * 1000)
        _run_explorer_cells(page)
        _wait_for_explorer(page)
        page.locator(".jp-Notebook-ExecutionIndicator[data-status='idle']").wait_for(
            timeout=RUN_SECONDS * 1000)
        page.locator(".widget-slider").first.scroll_into_view_if_needed()
        widget = page.locator(".jp-OutputArea-output:has(.widget-slider)").first
        widget.screenshot(path=ARTIFACTS / "explorer-before.png")

        # The notebook leaves the paper's gamma = 1/3. First move gamma (log scale, 1e-6 to
        # 1) to 67 % of its track, about 1e-2: still above the Eq. 15 limit, so the
        # readout changes its shares but not to "every step" ...
        src, text = _plot_src(page), _readout(page)
        _drag_slider_to(page, 0, 0.67)
        _wait_for_change(page, src, text, "the γ slider to about 1e-2")
        widget.screenshot(path=ARTIFACTS / "explorer-after-gamma-1e-2.png")

        # ... then to 42 % of its track, about 3e-4: a pixel either way stays well below
        # the 1e-3 up to which Eq. 15 held in every run of notebook 4's sweep. (The eta
        # and xi sliders change the SOEHF by less than the readout's digits here.)
        src, text = _plot_src(page), _readout(page)
        assert "every step;" not in text           # at gamma = 1e-2 it did not
        _drag_slider_to(page, 0, 0.42)
        _wait_for_change(page, src, text, "the γ slider to about 3e-4")
        assert _readout(page).count("Eq. 15 held at every step") == 2
        widget.screenshot(path=ARTIFACTS / "explorer-after-gamma.png")


@pytest.fixture()
def served(tmp_path):
    """``python -m ehf explore`` on a free port with a token; yields (base url, token) and
    stops it with SIGTERM afterwards (as a service manager would), checking that it exits
    0 and leaves no server process behind."""
    _check_importable(tmp_path)
    port, token = _free_port(), secrets.token_hex(16)
    log_path = tmp_path / "explore.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "ehf", "explore", f"--port={port}",
                                 f"--token={token}"], stdout=log, stderr=subprocess.STDOUT,
                                cwd=tmp_path, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + STARTUP_SECONDS
    try:
        while "served at" not in log_path.read_text():
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"ehf explore did not come up within {STARTUP_SECONDS} s (exit code "
                            f"{proc.poll()}); its output ends:\n{log_path.read_text()[-3000:]}")
            time.sleep(0.3)
        assert f"{base}/?token={token}" in log_path.read_text()
        yield base, token
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                code = proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                raise
            assert code == 0, log_path.read_text()[-2000:]
        leftover = subprocess.run(["pgrep", "-f", f"voila.*--port={port}"], capture_output=True)
        assert leftover.returncode == 1, f"a Voilà process outlived ehf explore: {leftover.stdout}"


def test_served_explorer_needs_its_token(served):
    base, token = served
    with urllib.request.urlopen(f"{base}/", timeout=10) as r:
        assert "/login" in r.url                      # no page without the token
    with urllib.request.urlopen(f"{base}/?token=not-{token}", timeout=10) as r:
        assert "/login" in r.url


@needs_browser
def test_served_explorer_sliders_redraw(served):
    """The page ``ehf explore`` serves, without JupyterLab: move γ, see both change."""
    base, token = served
    ARTIFACTS.mkdir(exist_ok=True)
    with _page("served", 1100) as page:
        page.goto(f"{base}/?token={token}", timeout=STARTUP_SECONDS * 1000)
        page.locator(".jupyter-widgets img").first.wait_for(timeout=RUN_SECONDS * 1000)
        page.locator(".widget-htmlmath").first.wait_for(timeout=RUN_SECONDS * 1000)
        # The widgets only: no code, no file browser, no menu (JupyterLab's "Kernel").
        assert not page.locator(".jp-InputArea-editor, .jp-FileBrowser").count()
        assert not page.get_by_role("menuitem", name="Kernel").count()
        page.screenshot(path=ARTIFACTS / "served-before.png", full_page=True)
        src, text = _plot_src(page), _readout(page)
        assert "RMSE against truth" in text
        _drag_slider_to(page, 0, 0.42)            # gamma about 3e-4: Eq. 15 holds
        _wait_for_change(page, src, text, "the served page's γ slider to about 3e-4")
        assert _readout(page).count("Eq. 15 held at every step") == 2
        page.screenshot(path=ARTIFACTS / "served-after-gamma.png", full_page=True)


def test_explore_on_a_taken_port_says_so_before_printing_an_address(capsys):
    """Another server holds the port: one line, at once, and no address (with its token)
    printed for the other server to receive."""
    from ehf.apps import cli
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        start = time.monotonic()
        assert cli.main(["explore", "--port", str(port)]) == 1
        assert time.monotonic() - start < 10
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1, (out, err)
    assert f"port {port} on 127.0.0.1 is taken by another server" in err


@pytest.mark.slow
def test_the_server_ends_with_its_parent_even_killed_outright(tmp_path):
    """``ehf explore`` killed by SIGKILL (nothing of it can run): its Voila server gets
    SIGTERM from the kernel and stops, kernels included; the next server removes the
    temporary folder the killed one left."""
    import psutil
    from ehf.apps import served
    parent = subprocess.Popen(
        [sys.executable, "-c", "import time; from ehf.apps import served; "
         "s = served.Server().start(); print(s.port, s.process.pid, flush=True); "
         "time.sleep(600)"], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port, pid = (int(v) for v in parent.stdout.readline().split())
        folders = list(Path(tempfile_dir()).glob(f"{served.FOLDER_PREFIX}{parent.pid}-*"))
        assert len(folders) == 1 and psutil.pid_exists(pid)
        parent.kill()
        parent.wait(10)
        try:
            psutil.Process(pid).wait(30)          # the server's own SIGTERM
        except psutil.NoSuchProcess:
            pass
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == "zombie"
        with pytest.raises(OSError):
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2)
        served._remove_stale_folders()
        assert not folders[0].exists()
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(10)


def tempfile_dir():
    import tempfile
    return tempfile.gettempdir()


def test_the_servers_token_is_not_in_the_process_list():
    """Issue 23 item 16: the token went on Voila's command line, which every local user can
    read (ps); it now comes from a config file in the server's own 0700 folder, and the
    page still asks for it."""
    import http.client
    import psutil
    from ehf.apps import served
    with served.Server() as server:
        for p in [psutil.Process(server.process.pid),
                  *psutil.Process(server.process.pid).children(recursive=True)]:
            assert server.token not in " ".join(p.cmdline())
        config = Path(server.log_path).parent / "config"
        assert oct(config.stat().st_mode & 0o777) == oct(0o700)
        for path, wanted in (("/", 302), (f"/?token={server.token}", 200)):
            conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=60)
            conn.request("GET", path)
            status = conn.getresponse().status
            conn.close()
            assert status == wanted, (path, status)
