"""The spiroflow CLI: library functions, --json, and one-line errors with exit code 2."""

import json
import subprocess
import sys

import pytest

from app import cli
from app.cli_args import default_policy_path
from sim import DEFAULT_TARGET


def test_run_grasp_returns_result():
    res = cli.run_grasp(DEFAULT_TARGET)
    assert res["enclosed"] and res["caged"] and res["links_in_contact"] >= 4
    assert res["target"] == list(DEFAULT_TARGET) and res["object"] == {"shape": "cylinder", "size": 0.03}


def test_grasp_json_is_last_stdout_line(capsys):
    assert cli.main(["grasp", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    payload = json.loads(out[-1])
    assert payload["enclosed"] is True and "coverage_deg" in payload and "winding_deg" in payload


@pytest.mark.parametrize(
    "argv, words",
    [
        (["grasp", "--target", "0.5", "0.5"], "outside the workspace"),
        (["grasp", "--object", "blob:0.03"], "unknown object shape"),
        (["grasp", "--object", "cylinder:0"], "> 0"),
        (["grasp", "--target", "x", "0.3"], "expected a number"),
        (["render", "--target", "-0.144", "0.317"], "required"),
        (["nope"], "invalid choice"),
        (["reproduce", "--iters", "0", "-o", "/tmp/x"], "--iters: must be in"),
        (["reproduce", "--data", "/nonexistent.h5", "-o", "/tmp/x"], "nonexistent"),
        (["serve", "--host", "10.1.2.3", "--port", "0"], "--token"),
    ],
)
def test_bad_input_is_one_stderr_line_and_exit_2(argv, words):
    proc = subprocess.run([sys.executable, "-m", "app.cli", *argv], check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "argv, words",
    [
        (["train", "--patch", "3", "-o", "/tmp/x"], "--patch: invalid choice: 3"),
        (["train", "--patch", "0", "-o", "/tmp/x"], "--patch: invalid choice: 0"),
        (["train", "--lr", "nan", "-o", "/tmp/x"], "--lr: must be a number in (0, 1]"),
        (["train", "--batch", "0", "-o", "/tmp/x"], "--batch: must be in 1.."),
        (["train", "--max-demos", "-1", "-o", "/tmp/x"], "--max-demos: must be in 0.."),
        (["eval", "--policy", "pyproject.toml", "--seed", "-1"], "--seed: must be in 0.."),
        (["eval", "--policy", "pyproject.toml", "--time-scale", "inf"], "--time-scale: must be a number"),
        (["sample", "--policy", "pyproject.toml", "--target", "nan", "0.3"], "--target: must be a finite number"),
        (["study", "size", "--policy", "pyproject.toml", "--n", "0", "-o", "/tmp/x"], "--n: must be in 1.."),
        (["study", "size", "--policy", "pyproject.toml", "--threads", "0", "-o", "/tmp/x"], "--threads: must be in 1.."),
        (["export", "--policy", "pyproject.toml", "--target", "0.1", "0.3", "--rate", "0", "-o", "/tmp/x"], "--rate: must be"),
        (["demos", "generate", "--population", "1", "-o", "/tmp/x.h5"], "--population: must be in 2.."),
        (["coverage", "--robust-mm", "1", "-o", "/tmp/x"], "unrecognized arguments"),
        (["serve", "--port", "70000"], "--port: must be in 0..65535"),
    ],
)
def test_numeric_options_are_checked_while_parsing(argv, words, capsys):
    """A number that would reach a config unchecked is one argparse line and exit 2, before any work."""
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


def test_render_writes_png(tmp_path):
    out = tmp_path / "grasp.png"
    res = cli.run_render(DEFAULT_TARGET, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    assert res["enclosed"]


def test_render_to_unwritable_path_exits_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli.main(["render", "-o", str(blocker / "sub" / "a.png")]) == 2
    assert "error" in capsys.readouterr().err


def test_help_explains_each_subcommand():
    for cmd in ("grasp", "render"):
        proc = subprocess.run([sys.executable, "-m", "app.cli", cmd, "--help"], check=False, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0 and "--json" in proc.stdout and "--target" in proc.stdout


def test_serve_refuses_a_public_host_without_a_token():
    proc = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--host", "0.0.0.0", "--port", "0"], check=False,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--token" in lines[0]


def test_serve_starts_prints_its_url_and_stops_on_sigterm(tmp_path):
    import signal
    import time
    import urllib.request

    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", "0", "--workdir", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        t0 = time.time()
        while time.time() - t0 < 120:
            line = proc.stdout.readline()
            lines.append(line)
            if line.startswith("PORT="):
                break
        assert lines[0].startswith("spiroflow is running: http://127.0.0.1:"), lines
        assert not any("viser" in ln.lower() and "websocket" in ln.lower() for ln in lines)  # no internal banner
        port = int(lines[-1].strip().split("=")[1])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=30) as r:
            health = json.loads(r.read())
        # The shipped default policy is in use from the start (when the package has one).
        assert health["demos"] == 30 and health["policy"] is default_policy_path().is_file()
        assert (tmp_path / "demos.h5").exists()  # worked on a copy of the shipped dataset
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


WITHOUT_APP_EXTRA = """
import importlib.abc, runpy, sys
BLOCKED = {blocked!r}
class Blocker(importlib.abc.MetaPathFinder):  # as if the [app] extra were not installed
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}}")
sys.meta_path.insert(0, Blocker())
sys.argv = ["spiroflow", *sys.argv[1:]]
runpy.run_module("app.cli", run_name="__main__")
"""


def test_the_cli_runs_without_the_app_extra_and_serve_says_what_to_install(tmp_path):
    """pyproject's [app] extra holds what serving imports: without it a grasp runs and `serve`
    refuses in one line that names the extra."""
    from app.cli_serve import APP_MODULES

    script = tmp_path / "without_app.py"
    script.write_text(WITHOUT_APP_EXTRA.format(blocked=set(APP_MODULES)))

    def run(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(script), *argv], check=False, capture_output=True, text=True,
                              timeout=300, cwd=str(tmp_path))

    grasp = run("grasp", "--json")
    assert grasp.returncode == 0, grasp.stderr
    assert json.loads(grasp.stdout.strip().splitlines()[-1])["enclosed"] is True
    serve = run("serve", "--port", "0")
    assert serve.returncode == 2
    lines = serve.stderr.strip().splitlines()
    assert len(lines) == 1 and "spiroflow[app]" in lines[0] and "viser" in lines[0]


HEAVY_MODULES = ("torch", "matplotlib", "scipy.interpolate", "scipy.stats", "viser")
"""What takes a second or more to load: a command that needs one loads it when it runs."""


def test_help_and_a_refused_argument_load_no_heavy_module():
    """Every subcommand's parser builds, and a refused argument is reported, before any of
    :data:`HEAVY_MODULES` is loaded: help and errors come back in a fraction of a second."""
    probe = ("import sys\nfrom app import cli\ncli.build_parser()\ncode = cli.main(['grasp', '--target', '9', '9'])\n"
             f"print(code, [m for m in {HEAVY_MODULES!r} if m in sys.modules])")
    p = subprocess.run([sys.executable, "-c", probe], check=False, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split(maxsplit=1) == ["2", "[]\n"], p.stdout
    assert "outside the workspace" in p.stderr
