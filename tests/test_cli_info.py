"""`redpar info` and the CLI's error handling."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from redpar.cli import main


def test_info_prints_the_table(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "smc_target" in out and "pd_target" in out and "0.3074" in out


def test_info_json(capsys):
    assert main(["info", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    cen = data["model"]["centroid"]
    assert cen["cond_j"] == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(data["model"]["smc_target"]["q_m"], [0.3, 0.1])
    assert data["robot"]["working_mode"] == [1.0, 1.0, 1.0]


def test_info_other_mode_and_params_file(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text("[robot]\nend_effector_mass = 0.5\n")
    assert main(["info", "--params", str(f), "--mode=-1,-1,-1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["robot"]["working_mode"] == [-1.0, -1.0, -1.0]
    assert min(data["model"]["centroid"]["mass_eigenvalues_kg"]) == pytest.approx(0.8074, abs=1e-3)


@pytest.mark.parametrize(
    ("args", "code", "msg"),
    [
        (["info", "--mode", "1,2,3"], 3, "--mode must be"),
        (["info", "--params", "/nonexistent/x.toml"], 3, "no such parameter file"),
        (["nosuchcommand"], 2, "No such command"),
        (["info", "--bogus"], 2, "No such option"),
    ],
)
def test_bad_arguments_exit_cleanly(args, code, msg, capsys):
    assert main(args) == code
    err = capsys.readouterr().err
    assert msg in err
    assert "Traceback" not in err


# --------------------------------------------------------------------------- the outermost handler


@pytest.fixture
def extra_command():
    """Register a throw-away subcommand on the click group (removed afterwards)."""
    import click

    from redpar.cli import app

    added = []

    def add(name, fn):
        app.add_command(click.Command(name, callback=fn))
        added.append(name)

    yield add
    for name in added:
        app.commands.pop(name, None)


def _boom():
    raise ZeroDivisionError("division by zero in a bug")


def test_unexpected_exception_is_exit_70_and_one_line(extra_command, capsys, monkeypatch):
    monkeypatch.delenv("REDPAR_DEBUG", raising=False)
    extra_command("boom", _boom)
    assert main(["boom"]) == 70
    err = capsys.readouterr().err
    assert err == (
        "redpar: internal error: ZeroDivisionError: division by zero in a bug "
        "(set REDPAR_DEBUG=1 for the traceback)\n"
    )


def test_redpar_debug_keeps_the_traceback(extra_command, capsys, monkeypatch):
    monkeypatch.setenv("REDPAR_DEBUG", "1")
    extra_command("boom", _boom)
    assert main(["boom"]) == 70
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):") and "_boom" in err
    assert err.splitlines()[-1] == "redpar: internal error: ZeroDivisionError: division by zero in a bug"


def test_os_error_is_exit_3_naming_the_file(extra_command, capsys, tmp_path):
    def write():
        (tmp_path / "no-such-dir" / "x").write_text("x")

    extra_command("write", write)
    assert main(["write"]) == 3
    err = capsys.readouterr().err
    assert err == f"redpar: error: {tmp_path / 'no-such-dir' / 'x'}: No such file or directory\n"


def test_usage_errors_are_one_line(capsys):
    assert main(["info", "--bogus"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--bogus" in err  # click's wording varies between its versions
    assert err.startswith("redpar: usage error: No such option") and err.endswith(
        "(see 'redpar info --help')\n"
    )


# --------------------------------------------------------------------------- the light package


def test_import_redpar_is_light_and_jax_modules_turn_on_float64():
    code = (
        "import sys, redpar\n"
        "light = not any(m in sys.modules for m in ('jax', 'numpy', 'click'))\n"
        "names = [getattr(redpar, n) for n in redpar.__all__]\n"
        "import redpar.sim, jax.numpy as jnp\n"
        "print(light, len(names), jnp.asarray(0.1).dtype)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["True", str(len(__import__("redpar").__all__)), "float64"]


def test_python_dash_m_redpar(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "redpar", "--version"], capture_output=True, text=True, timeout=120
    )
    assert (proc.returncode, proc.stdout.strip(), proc.stderr) == (0, "redpar, version 0.1.0", "")
    # the console script's outermost handler: a bad value is exit 3 and one line, via os._exit
    proc = subprocess.run(
        [sys.executable, "-m", "redpar", "demo", "--duration=nan", "--out", str(tmp_path / "d")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 3
    assert proc.stderr == "redpar: error: --duration must be a finite number in [0.1, 3600] s, got nan\n"
    assert not (tmp_path / "d").exists()


# --------------------------------------------------------------------------- --out checks


def test_check_output_dir_creates_nothing(tmp_path):
    from redpar._cli_common import check_output_dir, check_output_file
    from redpar.errors import InvalidInputError

    (tmp_path / "file").write_text("x")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    check_output_dir(tmp_path / "new" / "deeper")  # creatable: fine, and not created
    check_output_file(tmp_path / "new" / "c.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dangling", "file"]
    cases = [
        (tmp_path / "file", "it is a file"),
        (tmp_path / "file" / "sub", f"it is inside {tmp_path / 'file'}, which is a file"),
        (tmp_path / "dangling" / "sub", "not a directory"),
        (Path("/sys/redpar"), "/sys is a virtual file system"),
        (Path("/proc/1/redpar"), "/proc is a virtual file system"),
    ]
    for path, msg in cases:
        with pytest.raises(InvalidInputError, match=re.escape(msg)):
            check_output_dir(path)
    with pytest.raises(InvalidInputError, match="it is a directory"):
        check_output_file(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dangling", "file"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_check_output_dir_read_only_folder(tmp_path):
    from redpar._cli_common import check_output_dir
    from redpar.errors import InvalidInputError

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(InvalidInputError, match="is not writable"):
            check_output_dir(ro / "out")
    finally:
        ro.chmod(0o755)


# --------------------------------------------------------------------------- deploy exit codes


def test_fault_in_the_control_law_is_exit_70(tmp_path, capsys, monkeypatch):
    """An exception inside the control law is a bug (70), not a board error (5); outputs are zeroed."""
    from redpar.deploy import controller

    art = tmp_path / "c.json"
    assert main(["export", "--region", "disc", "--out", str(art)]) == 0

    from redpar.deploy.loop import WARMUP_STEPS

    calls = []
    real_step = controller.TickController.step

    def broken_step(self, r1, r2, r3, dt):  # fine through the warm-up, then raises in the loop's ticks
        calls.append(1)
        if len(calls) > WARMUP_STEPS + 5:
            raise FloatingPointError("the law blew up")
        return real_step(self, r1, r2, r3, dt)

    monkeypatch.setattr(controller.TickController, "step", broken_step)
    out = tmp_path / "run"
    capsys.readouterr()
    code = main(["deploy", "--artifact", str(art), "--duration", "0.05", "--no-plots", "--out", str(out)])
    err = capsys.readouterr().err.splitlines()
    assert code == 70, err
    assert err[0].startswith("redpar deploy: ") and len(err) == 2, err
    assert err[1].startswith("redpar: internal error: fault stop:") and "controller" in err[1], err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop_reason"] == "fault" and summary["fault_source"] == "controller"
    assert summary["sim_final_torque_nm"] == [0.0, 0.0, 0.0]
