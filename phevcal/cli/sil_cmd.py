"""CLI: phevcal sil -- software-in-the-loop: plant and controller in two processes, CAN frames only."""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log


@handle_errors
def command(
    plant: str = typer.Option("physics", "--plant", help="physics (nominal paper_phev), analytic (bench test "
                              "powertrain), or a plant artifact NAME[@VERSION] / path."),
    strategy: str = typer.Option("rule-based", "--strategy", help="rule-based, ecms[:LAMBDA|:optimal], "
                                 "a-ecms[:LAMBDA0,KP,KI], rl-ecms:AGENT, rl:AGENT, onnx:PATH."),
    cycle: str = typer.Option("wltc", "--cycle", help="A built-in cycle name or a CSV (time_s,speed_mps)."),
    realtime: bool = typer.Option(False, "--realtime", help="Pace one plant step every dt/K s of wall time and "
                                  "count missed control deadlines (default: lock-step, as fast as possible)."),
    speedup: float = typer.Option(10.0, "--speedup", help="K: real-time speed-up (deadline = dt/K)."),
    bus: str = typer.Option("unix", "--bus", help="unix[:PATH], tcp[:127.0.0.1:PORT], virtual[:NAME] "
                            "(controller in a thread of this process) or socketcan:IFACE."),
    dbc: Path = typer.Option(None, "--dbc", exists=True, dir_okay=False, help="A DBC file (default: phevcal's)."),
    timeout_s: float = typer.Option(2.0, "--timeout-s", help="Lock-step: how long to wait for a command."),
    max_steps: int = typer.Option(None, "--max-steps", help="Run only the first N steps of the cycle."),
    drop_frac: float = typer.Option(0.0, "--drop-frac", help="Fault injection: fraction of EMS_Cmd frames dropped."),
    delay_frac: float = typer.Option(0.0, "--delay-frac", help="Fault injection: fraction of EMS_Cmd frames delayed."),
    delay_s: float = typer.Option(0.0, "--delay-s", help="Fault injection: delay of a delayed frame (s)."),
    kill_at_step: int = typer.Option(None, "--kill-controller-at", help="Fault injection: kill the controller "
                                     "process at this step."),
    seed: int = typer.Option(0, "--seed", help="Seed of the fault injection."),
    reference: bool = typer.Option(True, "--reference/--no-reference", help="Also run the strategy in-process "
                                   "(offline and DBC-quantised) and report the difference."),
    out: Path = typer.Option(None, "--out", help="Results root (default: $PHEVCAL_HOME/sil)."),
    as_json: bool = JSON_OPT,
):
    """Software-in-the-loop run of plant and controller over CAN (DBC frames, two processes)."""
    from phevcal.errors import PhevcalError
    from phevcal.paths import artifacts_root
    from phevcal.sil import reference as ref
    from phevcal.sil import result as R
    from phevcal.sil.bench import SilConfig, run_sil
    from phevcal.sil.dbc import Codec, load_dbc

    for name, val in (("--drop-frac", drop_frac), ("--delay-frac", delay_frac)):
        if not 0.0 <= val <= 1.0:
            raise PhevcalError(f"{name} must be a fraction in [0, 1], got {val}", channel=name, fix="e.g. 0.05")
    if drop_frac + delay_frac > 1.0:
        raise PhevcalError("--drop-frac + --delay-frac exceed 1", channel="--drop-frac", fix="lower one of them")
    if speedup <= 0:
        raise PhevcalError(f"--speedup must be > 0, got {speedup}", channel="--speedup", fix="e.g. --speedup 10")
    cfg = SilConfig(plant=plant, strategy=strategy, cycle=cycle, bus=bus, realtime=realtime, speedup=speedup,
                    dbc=str(dbc) if dbc else None, timeout_s=timeout_s, max_steps=max_steps, drop_frac=drop_frac,
                    delay_frac=delay_frac, delay_s=delay_s, kill_at_step=kill_at_step, seed=seed)
    work = Path(tempfile.mkdtemp(prefix="phevcal-sil-run-"))
    try:
        res = run_sil(cfg, log=log, workdir=work)
        off = q = None
        if reference:
            p = res["plant"]
            spec = res["cfg"]["strategy"]  # as resolved (ecms:optimal -> ecms:<lambda>)
            off = ref.offline(p, spec, res["t"], res["v"], res["a"], res["dist"])
            q = ref.quantised(p, spec, res["t"], res["v"], res["a"], res["dist"], Codec(load_dbc(cfg.dbc)), plant)
        root = out or (artifacts_root() / "sil")
        doc = R.build(res, offline_rec=off, quantised_rec=q, run_id=R.run_id_for(res["cfg"]))
        run_dir = R.write(doc, root, res["controller_log"])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    _track(doc, run_dir)
    summary = {k: v for k, v in doc.items() if k != "trajectory"}
    summary["run_dir"] = str(run_dir)

    def human(d):
        r, lat, tm = d["result"], d["latency"], d["timing"]
        typer.echo(f"SIL {d['strategy']} on {d['plant']['name']}, {d['cycle']['name']} ({d['cycle']['steps']} steps), "
                   f"{tm['mode']}{' x%g' % tm['speedup'] if tm['speedup'] else ''}, wall {tm['wall_s']:.1f} s")
        fl = r["fuel_l_per_100km"]
        typer.echo(f"  fuel {r['fuel_g']:.1f} g ({fl:.3f} L/100 km; SOC-corrected "
                   f"{r.get('corrected_fuel_l_per_100km', float('nan')):.3f}), final SOC {r['soc_final_frac']:.4f}"
                   if fl is not None else f"  fuel {r['fuel_g']:.1f} g, final SOC {r['soc_final_frac']:.4f}")
        if lat["n"]:
            typer.echo(f"  latency median {lat['median_s'] * 1e3:.2f} ms, p99 {lat['p99_s'] * 1e3:.2f} ms, "
                       f"max {lat['max_s'] * 1e3:.2f} ms (deadline {tm['deadline_s'] * 1e3:.0f} ms)")
        typer.echo(f"  deadline misses {d['deadline_misses']}, fallback steps {d['fallback_steps']}, "
                   f"late frames {d['late_frames']}, controller lost at step {d['controller_lost_at_step']}")
        for key, rr in d["reference"].items():
            df = rr["difference"]
            extra = (f", within tolerance {rr['within_tolerance']}" if "within_tolerance" in rr
                     else f", identical {rr['identical']}")
            cf = df.get("corrected_fuel_rel")
            typer.echo(f"  vs {key} in-process: fuel {rr['fuel_g']:.1f} g (diff {df['fuel_g_abs']:.3f} g, "
                       f"{(df['fuel_rel'] or 0) * 100:.3f} %"
                       + (f"; SOC-corrected {cf * 100:.3f} %" if cf is not None else "")
                       + f"), max |dSOC| {df['soc_max_abs']:.2e}{extra}")
        typer.echo(f"  results: {d['run_dir']}/result.json")

    emit(summary, as_json, human)


def _track(doc, run_dir):
    """Record the run in the tracking store (best effort: a SIL run is complete without it)."""
    try:
        from phevcal.hashing import sha256_file
        from phevcal.tracking import Store

        st = Store()
        lat = doc["latency"]
        off = (doc["reference"].get("offline") or {}).get("difference") or {}
        rel = off.get("corrected_fuel_rel", off.get("fuel_rel"))

        def ms(x):
            return None if x is None else 1e3 * x

        st.record_run("sil", params=doc["config"], argv=sys.argv,
                      metrics={"fuel_g": doc["result"]["fuel_g"], "soc_final_frac": doc["result"]["soc_final_frac"],
                               "corrected_fuel_l_per_100km": doc["result"].get("corrected_fuel_l_per_100km"),
                               "deadline_misses": doc["deadline_misses"], "fallback_steps": doc["fallback_steps"],
                               "latency_median_ms": ms(lat["median_s"]), "latency_p99_ms": ms(lat["p99_s"]),
                               "latency_max_ms": ms(lat["max_s"]),
                               "fuel_diff_pct": None if rel is None else 100.0 * rel,
                               "soc_max_diff_frac": off.get("soc_max_abs")},
                      artifacts=[("sil", Path(run_dir) / "result.json", sha256_file(Path(run_dir) / "result.json"))])
        st.close()
    except Exception as e:  # noqa: BLE001 - tracking must not fail a finished bench run
        log(f"sil: not recorded in the tracking store ({e})")
