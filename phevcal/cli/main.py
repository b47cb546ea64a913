"""The ``phevcal`` command line: one module per command, each a thin shell over a stage."""

from __future__ import annotations

import importlib

import typer

app = typer.Typer(
    name="phevcal",
    help="PHEV calibration toolchain and energy-management workbench.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# (command name, module under phevcal.cli, attribute) -- each module owns its command.
COMMANDS = [
    ("synth", "synth_cmd"),
    ("ingest", "ingest_cmd"),
    ("calibrate", "calibrate_cmd"),
    ("select-features", "features_cmd"),
    ("fit-residual", "residual_cmd"),
    ("diagnose", "diagnose_cmd"),
    ("train-agent", "train_cmd"),
    ("evaluate", "evaluate_cmd"),
    ("report", "report_cmd"),
    ("run", "run_cmd"),
    ("demo", "demo_cmd"),
    ("export", "export_cmd"),
    ("sil", "sil_cmd"),
    ("gc", "gc_cmd"),
    ("cycles", "cycles_cmd"),
]
# listing command groups: (group name, module) -- the module exposes a typer.Typer called `app`.
GROUPS = [
    ("runs", "runs_cmd"),
    ("datasets", "datasets_cmd"),
    ("plant", "plant_cmd"),
    ("agents", "agents_cmd"),
]

for _name, _mod in COMMANDS:
    _m = importlib.import_module(f"phevcal.cli.{_mod}")
    app.command(_name, help=(_m.command.__doc__ or "").strip().split("\n")[0],
                epilog=getattr(_m, "EPILOG", None))(_m.command)

for _name, _mod in GROUPS:
    _m = importlib.import_module(f"phevcal.cli.{_mod}")
    app.add_typer(_m.app, name=_name)


if __name__ == "__main__":  # pragma: no cover
    app()
