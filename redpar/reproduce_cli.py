"""The ``redpar reproduce`` command: a thin shell over :mod:`redpar.reproduce` (imported in the command,
after its inputs are checked: importing this module is cheap, :mod:`redpar._cli_common`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from ._cli_common import check_number, check_output_dir, closed_loop_xla, emit_json, json_option, out_option
from ._progress import progress_option
from .reproduce_defaults import MAX_BETA, REPRO_BETA

__all__ = ["register"]


def register(group: click.Group) -> None:
    """Add ``redpar reproduce`` to the command group."""

    @group.command("reproduce")
    @out_option("out/reproduce")
    @click.option("--beta", type=float, default=None,
                  help=f"SMC tanh slope β [s/m] (default {REPRO_BETA:g}, inside the safe envelope's β limit, "
                       "which reproduce.json reports as beta_limit).")
    @click.option("--quick", is_flag=True, help="Reduced sweeps: 4 β values, 3 friction scales.")
    @json_option
    @progress_option
    def reproduce_cmd(out: Path, beta: float | None, quick: bool, json_out: bool) -> None:
        """The paper's PD and SMC experiments (Section IV) with friction; figures and reproduce.json."""
        if beta is not None:
            check_number("--beta", beta, 0.0, MAX_BETA, lo_open=True, unit="s/m")
        check_output_dir(out)
        compile_options = closed_loop_xla()
        from .reproduce import PD_TARGET, SMC_TARGET, ReproSettings, reproduce

        kw: dict[str, Any] = {"compile": compile_options, **({} if beta is None else {"beta": beta})}
        settings = ReproSettings.quick(**kw) if quick else ReproSettings(**kw)
        js = reproduce(out, settings)
        if json_out:
            emit_json(js)
            return
        pd, smc = js["pd"], js["smc"]
        echo = click.echo
        echo(f"redpar reproduce: {settings.n_poses} start poses, stick-slip friction "
             f"(τ_c = {js['friction']['coulomb'][0]:g} N·m), {settings.duration:g} s at 1 kHz")
        echo(f"  PD  (K_p 110, K_v 5) → {PD_TARGET}: mean steady-state error "
             f"{pd['steady_state_error_m'] * 1e3:.3f} mm (band radius {pd['band_radius_m'] * 1e3:.3f} mm), "
             f"RMS torque {pd['rms_torque_Nm']:.4f} N·m")
        echo(f"  SMC (Λ 7.5, K 8, β {settings.beta:g}) → {SMC_TARGET}: mean steady-state error "
             f"{smc['steady_state_error_m'] * 1e3:.4f} mm, RMS torque {smc['rms_torque_Nm']:.4f} N·m, "
             f"chattering {smc['chattering']:.3g} N·m/s")
        from .envelope import BetaLimit

        echo(f"  {BetaLimit.from_dict(js['beta_limit']).line()}")
        ls = js["beta_sweep_linear_settings"]
        first = "none" if ls["first_chattering_beta"] is None else (
            f"{ls['first_chattering_beta']:.1f} s/m = {ls['first_over_limit']:.3f} × the limit there")
        echo(f"  closed loop with the limit's settings at {SMC_TARGET}: limit "
             f"{ls['limit_at_target_s_per_m']:.1f} s/m, first chattering β {first}")
        echo(f"  acceptance: PD ≥ 1 mm {js['acceptance']['pd_error_at_least_1mm']}, "
             f"SMC ≤ PD/10 {js['acceptance']['smc_at_most_tenth_of_pd']}")
        echo(f"  wrote {Path(out) / 'reproduce.json'} and {len(js.get('figures', []))} figures "
             f"in {js['seconds']['total']:.1f} s")
