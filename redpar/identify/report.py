"""Outputs of ``redpar identify``: the parameter file, ``identify.json``, ``report.md``, the validation plot.

The parameter file is an ordinary redpar TOML file (:func:`redpar.params.save_toml`: tables ``[robot]``,
``[drive]``, ``[friction]``, and ``[pd]``/``[smc]`` when the base file has them), so every command reads it
with ``--params``.  Only the identified fields change —
``robot.actuator_inertia``, ``robot.end_effector_mass``, ``drive.rotor_inertia``, ``friction.viscous`` and
``friction.coulomb`` — the rest are the base file's (or the defaults).  The
provenance (sources, method, date, estimates ± σ) is a comment header, which the TOML reader ignores.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from .._cli_common import to_jsonable, write_json
from ..params import save_toml
from . import regressor as reg
from .pipeline import IdentificationResult, Prior

__all__ = ["estimates_table", "report_dict", "write_outputs", "write_params"]


def estimates_table(res: IdentificationResult, truth: Prior | None = None) -> list[dict[str, Any]]:
    """One row per estimated parameter: name, unit, prior, the two estimates ± σ, and the truth if known."""
    tpi = truth.pi if truth is not None else None
    rows = []
    for k, name in enumerate(res.wls.names):
        j = reg.param_index(name)
        kc = res.constrained.names.index(name)
        row: dict[str, Any] = {
            "name": name, "unit": reg.PARAM_UNITS[j], "prior": float(res.prior.pi[j]),
            "wls": float(res.wls.values[k]), "wls_sigma": float(res.wls.sigma[k]),
            "estimate": float(res.constrained.values[kc]), "sigma": float(res.constrained.sigma[kc]),
        }
        if res.constrained.sigma_iid is not None:
            row["sigma_iid"] = float(res.constrained.sigma_iid[kc])
        if tpi is not None:
            row["truth"] = float(tpi[j])
            row["rel_error"] = (row["estimate"] / row["truth"] - 1.0) if tpi[j] != 0 else None
        rows.append(row)
    return rows


def report_dict(res: IdentificationResult, truth: Prior | None = None,
                sources: list[str] | None = None) -> dict[str, Any]:
    """The content of ``identify.json``."""
    s = res.samples
    val = {k: v for k, v in res.validation.items() if k not in ("predicted", "measured")}
    lf = res.links_free
    links = {"method": lf.method,
             "parameters": [{"name": n, "prior": float(res.prior.pi[reg.param_index(n)]),
                             "estimate": float(lf.values[k]), "sigma": float(lf.sigma[k])}
                            for k, n in enumerate(lf.names)]}
    return {
        "redpar_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "sources": list(s.sources) if sources is None else sources,
        "validation_sources": [] if res.validation_samples is None else list(res.validation_samples.sources),
        "model": "J^T tau = M(q) qdd + C(q, qd) qd + N(q) + J^T (b omega + tau_c sgn omega), omega = J qd "
                 "(task space; the null space of J^T is invisible to the motion)",
        "method": res.chosen.method,
        "estimates": estimates_table(res, truth),
        "links_free_diagnostic": links,
        "condition_number": res.wls.condition_number,
        "residual_rms_n": res.chosen.residual_rms_n.tolist(),
        "sigma_method": res.chosen.sigma_method,
        "sigma_note": "sigma: the Newey-West (HAC) sandwich, because the encoder noise reaches the "
                      "regressor through the filtered, differentiated position and is correlated over about "
                      f"{1000.0 / s.cutoff_hz:.0f} samples; it matches the spread of the estimates over "
                      "noise seeds (docs/identification.md, section 5); sigma_iid treats the rows as "
                      "independent and is several times too small",
        "base_parameters": {
            "rank": res.base.rank, "condition_number": res.base.condition_number,
            "combinations": res.base.combinations, "unidentifiable": list(res.base.unidentifiable),
            "not_separable": list(res.base.not_separable),
        },
        "data": {
            "samples": int(s.t.size), "fitted": int(s.fit.sum()), "dropped": s.dropped,
            "cutoff_hz": s.cutoff_hz, "filter": "Butterworth order 4, zero-phase (sosfiltfilt)",
            "trim_s": s.trim_s, "min_joint_speed_rad_s": s.min_joint_speed, "stick_guard_s": s.stick_guard_s,
        },
        "validation": val,
        "timings_s": res.timings_s,
        "not_identified": {
            "torque_constant": "a common scale of the applied torques scales the whole parameter vector: "
                               "not identifiable from motion and torque; kept from the calibration",
        },
    }


def write_params(path: str | Path, res: IdentificationResult, base_sections: dict[str, Any],
                 sources: list[str]) -> Path:
    """The identified parameter file (module docstring): ``base_sections`` (the ``--params`` tables, parsed)
    with the identified fields replaced, and a provenance header."""
    path = Path(path)
    base = Prior.from_sections(base_sections)
    pi = base.pi
    for name, v in zip(res.chosen.names, res.chosen.values, strict=True):
        pi[reg.param_index(name)] = v
    robot, drive, friction = reg.to_params(pi, base.robot, base.drive, base.friction)
    sections = {k: v for k, v in base_sections.items() if k in ("pd", "smc")}
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_toml(tmp, robot=robot, drive=drive, friction=friction, **sections)
    body = tmp.read_text(encoding="utf-8")
    lines = [
        f"# Identified by redpar {__version__} `redpar identify` on "
        f"{_dt.datetime.now(_dt.UTC).strftime('%Y-%m-%dT%H:%M:%SZ')}",
        f"# method: {res.chosen.method}; data: {', '.join(sources)}",
        "# identified (value ± σ): " + "; ".join(
            f"{n} = {v:.5g} ± {s:.2g}" for n, v, s in zip(res.chosen.names, res.chosen.values,
                                                        res.chosen.sigma, strict=True)),
        f"# validation R² = {res.validation['r2']:.4f} ({res.validation['on']}); every other field is the "
        "base parameter file's",
        "",
    ]
    tmp.write_text("\n".join(lines) + body, encoding="utf-8")
    tmp.replace(path)
    return path


def _with_gaps(t: np.ndarray, *cols: np.ndarray) -> tuple[np.ndarray, ...]:
    """``t`` and ``cols`` with a NaN row wherever the samples skip (the stiction rule leaves gaps), so that a
    line is not drawn across a gap."""
    dt = np.diff(t)
    if dt.size == 0:
        return (t, *cols)
    cut = np.flatnonzero(dt > 1.5 * np.median(dt)) + 1
    return tuple(np.insert(np.asarray(c, float), cut, np.nan, axis=0) for c in (t, *cols))


def plot_validation(res: IdentificationResult, path: str | Path, zoom_s: float = 2.0) -> Path:
    """Measured and predicted task force over the validation samples: F_x and F_y (rows), the whole run (left)
    and a ``zoom_s`` window at its middle (right), where the two curves are told apart, and their difference
    (bottom row).  The measurement is drawn wide and grey under the prediction's thin line, so neither hides
    the other."""
    from .._plotting import save_figure, subplots

    v = res.validation
    s = res.validation_samples if res.validation_samples is not None else res.samples
    t = s.t[s.fit]
    meas, pred = np.asarray(v["measured"]), np.asarray(v["predicted"])
    tg, mg, pg = _with_gaps(t, meas, pred)
    mid = 0.5 * (t[0] + t[-1]) if t.size else 0.0
    window = (mid - 0.5 * zoom_s, mid + 0.5 * zoom_s)
    fig, axes = subplots(3, 2, figsize=(13, 8.2), sharex="col", gridspec_kw={"width_ratios": [2.2, 1]})
    for col, ax_col in enumerate(axes.T):
        for a in range(2):
            ax = ax_col[a]
            ax.plot(tg, mg[:, a], color="0.55", lw=2.4, label="measured Jᵀτ")
            ax.plot(tg, pg[:, a], color="C3", lw=0.9, label="predicted (identified model)")
            ax.set_ylabel(f"F_{'xy'[a]} [N]")
            ax.grid(alpha=0.3)
            where = f"a {zoom_s:g} s window" if col else "the whole run"
            ax.set_title(f"F_{'xy'[a]} over {where}: R² = {v['r2_axis'][a]:.4f}", fontsize=10)
        res_ax = ax_col[2]
        for a in range(2):
            res_ax.plot(tg, mg[:, a] - pg[:, a], lw=0.7, color=f"C{a}", label=f"residual F_{'xy'[a]}")
        res_ax.axhline(0.0, color="k", lw=0.6, label="zero residual")
        res_ax.set_ylabel("measured − predicted [N]")
        res_ax.set_xlabel("t [s] (fitted samples)")
        res_ax.set_title(f"residual: RMS {v['rms_n'] * 1e3:.2f} mN", fontsize=10)
        res_ax.grid(alpha=0.3)
        if col:
            res_ax.set_xlim(*window)
    for ax in axes[:, 0]:
        ax.axvspan(*window, color="tab:blue", alpha=0.1, label="the window on the right")
    handles, labels = [], []
    for ax in (axes[0, 0], axes[2, 0]):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncols=len(handles), fontsize=9, frameon=False)
    fig.suptitle(f"identification validation ({v['on']}): R² = {v['r2']:.4f}, RMS {v['rms_n'] * 1e3:.2f} mN")
    return save_figure(fig, path)


def _markdown(doc: dict[str, Any]) -> str:
    out = ["# Identification report", "",
           f"redpar {doc['redpar_version']}, {doc['created_utc']}; data: {', '.join(doc['sources'])}", "",
           f"Model: {doc['model']}.", "",
           f"Method: {doc['method']}.  Condition number of the column-scaled regressor of the estimated "
           f"parameters: {doc['condition_number']:.3g}; residual RMS "
           f"{', '.join(f'{r * 1e3:.3g}' for r in doc['residual_rms_n'])} mN (x, y).", ""]
    has_truth = any("truth" in r for r in doc["estimates"])
    head = "| parameter | unit | prior | estimate ± σ | WLS ± σ |" + (" truth | error |" if has_truth else "")
    out += [head, "|" + "---|" * (7 if has_truth else 5)]
    for r in doc["estimates"]:
        row = (f"| {r['name']} | {r['unit']} | {r['prior']:.5g} | {r['estimate']:.5g} ± {r['sigma']:.2g} | "
               f"{r['wls']:.5g} ± {r['wls_sigma']:.2g} |")
        if has_truth:
            e = r.get("rel_error")
            row += f" {r['truth']:.5g} | {'' if e is None else f'{100 * e:+.1f} %'} |"
        out.append(row)
    out += ["", f"σ: {doc['sigma_method']}.  {doc['sigma_note'][0].upper()}{doc['sigma_note'][1:]}."]
    ratios = [r["sigma"] / r["sigma_iid"] for r in doc["estimates"] if r.get("sigma_iid")]
    if ratios:
        out[-1] += f"  Here σ is {min(ratios):.1f}–{max(ratios):.1f}× sigma_iid."
    out.append("")
    lf = doc["links_free_diagnostic"]
    rot = [p for p in lf["parameters"] if p["name"].endswith("reflected_inertia")]
    out += ["## If the links were not trusted", "",
            f"{lf['method']}: the data would move the link parameters to "
            + ", ".join(f"{p['name']} {100 * (p['estimate'] / p['prior'] - 1):+.1f} %"
                        for p in lf["parameters"] if p["name"] not in {r['name'] for r in doc['estimates']})
            + "; the rotor inertias' σ becomes " + ", ".join(f"{p['sigma']:.2g}" for p in rot)
            + " kg·m² (J₁ + l₁²m₂ + I_act is one base parameter).", ""]
    v = doc["validation"]
    out += ["## Validation", "",
            f"On {v['on']}: predicted vs measured task force R² = {v['r2']:.4f} (x {v['r2_axis'][0]:.4f}, "
            f"y {v['r2_axis'][1]:.4f}), RMS {v['rms_n'] * 1e3:.3g} mN on the samples the stiction rule "
            f"keeps; "
            f"R² = {v['r2_all_samples']:.4f} on every trimmed sample; the prior model gives R² = "
            f"{v['prior_r2']:.4f}.", "", "![validation](identify_validation.png)", ""]
    b = doc["base_parameters"]
    out += ["## Identifiability", "",
            f"Rank of the full regressor ({reg.N_PARAMS} standard parameters): {b['rank']}; condition number "
            f"of its base columns {b['condition_number']:.3g}.", "",
            "No effect on the data (gravity-free robot): " + (", ".join(b["unidentifiable"]) or "none") + ".",
            "",
            "Only in combination with others: " + (", ".join(b["not_separable"]) or "none") + ".  The base "
            "parameters:", ""]
    for name, combo in b["combinations"].items():
        terms = name + "".join(f" {'−' if c < 0 else '+'} {abs(c):.4g}·{n}"
                               for n, c in combo.items() if n != name)
        out.append(f"- {terms}")
    d = doc["data"]
    out += ["", "## Data", "",
            f"{d['samples']} samples after trimming {d['trim_s']} s at each end, {d['fitted']} fitted "
            f"(dropped: {d['dropped']}); {d['filter']} at {d['cutoff_hz']:g} Hz; stiction rule: samples "
            f"within "
            f"±{d['stick_guard_s']:g} s of a joint slower than {d['min_joint_speed_rad_s']:g} rad/s are not "
            f"fitted.", "",
            f"Not identified: torque constant — {doc['not_identified']['torque_constant']}.", ""]
    return "\n".join(out)


def write_outputs(res: IdentificationResult, out_toml: str | Path, report_dir: str | Path,
                  base_sections: dict[str, Any], truth: Prior | None = None) -> dict[str, Path]:
    """Write the parameter file, ``identify.json``, ``report.md`` and ``identify_validation.png``."""
    rd = Path(report_dir)
    rd.mkdir(parents=True, exist_ok=True)
    sources = list(res.samples.sources)
    doc = report_dict(res, truth, sources)
    paths = {"params": write_params(out_toml, res, base_sections, sources),
             "json": write_json(rd / "identify.json", to_jsonable(doc)),
             "plot": plot_validation(res, rd / "identify_validation.png")}
    md = rd / "report.md"
    md.write_text(_markdown(doc), encoding="utf-8")
    paths["report"] = md
    return paths
