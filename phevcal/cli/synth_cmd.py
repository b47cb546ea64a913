"""CLI: phevcal synth -- drive a cycle on the virtual test vehicle and write a dyno log."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log


def _human(r: dict) -> None:
    typer.echo(f"wrote {r['out']}  ({r['rows']} rows at 10 Hz, {r['format']})")
    l100 = "n/a" if r["fuel_l_per_100km"] is None else f"{r['fuel_l_per_100km']:.2f}"
    typer.echo(f"cycle {r['cycle']}: {r['distance_km']:.3f} km, fuel {r['fuel_l']:.3f} L "
               f"({l100} L/100 km), SOC {r['soc_start_frac']:.3f} -> {r['soc_final_frac']:.3f}, "
               f"coolant {r['coolant_start_c']:.1f} -> {r['coolant_end_c']:.1f} degC, "
               f"{r['engine_starts']} engine starts")
    typer.echo(f"effects: {', '.join(r['effects']) or 'none'}; seed {r['seed']}")
    if "effect_delta" in r:
        d = r["effect_delta"]
        typer.echo(f"baseline without the plug-ins: {r['baseline']['out']}; difference: fuel {d['fuel_g']:+.1f} g "
                   f"({d['fuel_l_per_100km'] or 0.0:+.3f} L/100 km), final SOC {d['soc_final_frac']:+.4f}, "
                   f"coolant end {d['coolant_end_c']:+.2f} degC")


@handle_errors
def command(
    cycle: str = typer.Option(..., "--cycle", help="Cycle name (nedc, wltc, udds, hwfet, us06, ftp75) or a CSV time_s,speed_mps."),
    out: Path = typer.Option(..., "--out", help="Output log: .parquet, .csv or .mf4 (MDF4)."),
    effect: Optional[List[str]] = typer.Option(None, "--effect", help="Undeclared effect plug-in package.module:callable or file.py:callable (repeatable)."),
    effect_arg: Optional[List[str]] = typer.Option(None, "--effect-arg", help="key=value for a factory plug-in; INDEX:key=value with several --effect."),
    cold_start: bool = typer.Option(False, "--cold-start", help="Start with coolant and oil at ambient temperature."),
    coolant_temp_c: Optional[float] = typer.Option(None, "--coolant-temp-c", help="Initial coolant temperature (default 90 degC, warm)."),
    ambient_temp_c: float = typer.Option(25.0, "--ambient-temp-c", help="Test-cell temperature (degC)."),
    soc: float = typer.Option(0.34, "--soc", help="Initial SOC (fraction)."),
    soc_target: Optional[float] = typer.Option(None, "--soc-target", help="Charge-sustaining target SOC (default from the controller's TOML, 0.34)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the driver and sensor noise (and of the true unit unless --truth-seed)."),
    truth_seed: Optional[int] = typer.Option(None, "--truth-seed", help="Seed of the true unit's deviations (default: --seed)."),
    vehicle: str = typer.Option("paper_phev", "--vehicle", help="Nominal vehicle parameter set (name or TOML path)."),
    truth: str = typer.Option("default", "--truth", help="Truth-vehicle configuration TOML, 'default', or 'nominal' (no deviations)."),
    no_sensors: bool = typer.Option(False, "--no-sensors", help="Log exact signals (no noise, lag, quantisation)."),
    baseline_out: Optional[Path] = typer.Option(None, "--baseline-out", help="Also write the same test WITHOUT the --effect plug-ins (same seeds, same unit, driven in the same batch) and report the difference."),
    fmt: Optional[str] = typer.Option(None, "--format", help="csv, parquet or mdf4 (default: from the suffix)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output file."),
    as_json: bool = JSON_OPT,
):
    """Drive a cycle on the virtual test vehicle and write a dyno log (10 Hz, every canonical channel)."""
    from phevcal.synth import drive, write
    from phevcal.synth.writers import format_for

    from phevcal.errors import PhevcalError

    f = format_for(out, fmt)  # fail on a bad suffix before a minute of driving
    outs = [out] + ([baseline_out] if baseline_out is not None else [])
    if baseline_out is not None:
        format_for(baseline_out, fmt)
        if Path(baseline_out).resolve() == Path(out).resolve():
            raise PhevcalError("--baseline-out is the same file as --out", file=out, channel="--baseline-out",
                               fix="give the baseline log another name")
    for o in outs:
        if o.exists() and not overwrite:
            raise PhevcalError("output exists and would be overwritten", file=o,
                               fix="choose another output path, remove the file, or pass --overwrite")
    log(f"synth: driving {cycle} (seed {seed}{', with baseline' if baseline_out else ''}) ...")
    res = drive(cycle, effects=effect or [], effect_args=effect_arg or None, seed=seed, truth_seed=truth_seed,
                cold_start=cold_start, coolant_temp_c=coolant_temp_c, ambient_temp_c=ambient_temp_c, soc_frac=soc,
                soc_target_frac=soc_target, vehicle=vehicle, truth=truth, sensors=not no_sensors,
                baseline=baseline_out is not None,
                progress=lambda k, n: log(f"  {100 * k // max(n, 1)} % ({k / 10:.0f} of {n / 10:.0f} s)") if k % 3000 == 0 else None)
    res, base = res if baseline_out is not None else (res, None)
    # write both or neither: the baseline first into its temp name, then the main log
    path = write(res, out, fmt=f, overwrite=overwrite)
    summary = dict(res.summary, out=str(path), format=f, truth=res.meta["truth"]["source"])
    if base is not None:
        try:
            bpath = write(base, baseline_out, fmt=f, overwrite=overwrite)
        except BaseException:
            path.unlink(missing_ok=True)
            raise
        b = base.summary
        summary["baseline"] = {"out": str(bpath), "fuel_g": b["fuel_g"], "fuel_l_per_100km": b["fuel_l_per_100km"],
                               "soc_final_frac": b["soc_final_frac"], "coolant_end_c": b["coolant_end_c"]}
        l1, l0 = res.summary["fuel_l_per_100km"], b["fuel_l_per_100km"]
        summary["effect_delta"] = {"fuel_g": res.summary["fuel_g"] - b["fuel_g"],
                                   "fuel_l_per_100km": None if l1 is None or l0 is None else l1 - l0,
                                   "soc_final_frac": res.summary["soc_final_frac"] - b["soc_final_frac"],
                                   "coolant_end_c": res.summary["coolant_end_c"] - b["coolant_end_c"]}
    emit(summary, as_json, _human)
