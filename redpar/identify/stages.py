"""The identification stages of ``redpar demo``: excite a simulated plant that differs from the nominal
one, identify it, and hand the identified parameter file to the tuning stage.

The simulated truth (:data:`DEMO_TRUTH`): friction that differs per joint from the nominal 0.05 N·m /
0.01 N·m·s/rad — τ_c = (0.03, 0.05, 0.08) N·m, b = (0.006, 0.012, 0.009) N·m·s/rad —, a rotor inertia 1.3×
the nominal and a 0.2 kg payload.  The stages are command lines (``redpar excite`` twice: the
identification run and a validation run with another seed and base frequency; ``redpar identify`` with
``--truth``), so the demo runs them like its other stages; :func:`report_lines` renders the estimates
against the truth for the demo's report.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..params import DriveParams, FrictionParams, RobotParams, save_toml

__all__ = ["DEMO_TRUTH", "LAB_TOML", "demo_stages", "report_lines"]

#: The simulated plant of the demo's identification (module docstring).
DEMO_TRUTH = {
    "robot": RobotParams.paper().replace(end_effector_mass=0.2),
    "drive": DriveParams(rotor_inertia=1.3e-6),
    "friction": FrictionParams(viscous=(0.006, 0.012, 0.009), coulomb=(0.03, 0.05, 0.08)),
}
#: Where the identified parameter file goes, relative to the demo's folder.
LAB_TOML = Path("identify") / "lab.toml"


def demo_stages(out: Path) -> list[tuple[str, list[str], Path]]:
    """(name, command line, folder) of the identification stages under ``out/identify``; writes the truth
    file ``out/identify/truth.toml`` that the command lines name."""
    folder = Path(out) / "identify"
    folder.mkdir(parents=True, exist_ok=True)
    truth = save_toml(folder / "truth.toml", **DEMO_TRUTH)
    fit, val = folder / "excite", folder / "validate"
    common = ["--plant-params", str(truth), "--virtual-clock", "--no-plots"]
    return [
        ("excite", ["excite", "--out", str(fit), *common], fit),
        ("excite-validation",
         ["excite", "--out", str(val), "--seed", "1", "--base-hz", "0.25", *common], val),
        ("identify", ["identify", "--log", str(fit), "--validate", str(val),
                      "--out", str(Path(out) / LAB_TOML), "--truth", str(truth)], folder),
    ]


def report_lines(out: Path) -> list[str]:
    """A section for the demo's ``report.md``: the estimates against the truth, the validation R²."""
    path = Path(out) / "identify" / "identify.json"
    try:
        doc: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return ["## Identification", "",
                f"No identification result ({path} missing: see the stages above).", ""]
    lines = ["## Identification (simulated plant with per-joint friction)", "",
             "`redpar excite` ran two excitations of a simulated plant whose friction differs per joint "
             "from the nominal one (and rotor inertia 1.3×, payload 0.2 kg); `redpar identify` estimated "
             f"the parameters and wrote `{LAB_TOML.as_posix()}`, which the tuning stage used "
             "(`redpar tune --params`).", "",
             "| parameter | unit | nominal | estimate ± σ | truth | error |", "|---|---|---|---|---|---|"]
    for r in doc.get("estimates", []):
        e = r.get("rel_error")
        err = "" if e is None else f"{100 * e:+.1f} %"
        lines.append(f"| {r['name']} | {r['unit']} | {r['prior']:.4g} | {r['estimate']:.4g} ± "
                     f"{r['sigma']:.2g} | {r.get('truth', float('nan')):.4g} | {err} |")
    v = doc.get("validation", {})
    lines += ["", f"Validation on the second excitation: R² = {v.get('r2', float('nan')):.4f} (the "
              f"nominal model: {v.get('prior_r2', float('nan')):.4f}); condition number "
              f"{doc.get('condition_number', 0):.3g}. Full report: "
              "[identify/report.md](identify/report.md).", "",
              "![identification](identify/identify_validation.png)", ""]
    return lines
