"""CLI: phevcal export -- a plant as an FMI 2.0 co-simulation FMU, or its models/policies as ONNX."""

from __future__ import annotations

from pathlib import Path

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log


@handle_errors
def command(
    plant: str = typer.Option("physics", "--plant", help="physics, quasi-static, or a plant artifact "
                              "NAME[@VERSION] / path."),
    fmt: str = typer.Option(..., "--format", help="fmu (the plant, FMI 2.0 co-simulation) or onnx (each residual "
                            "model of the plant and each agent policy trained on it)."),
    out: Path = typer.Option(..., "--out", help="Output directory (must not exist; written atomically)."),
    agent: list[str] = typer.Option(None, "--agent", help="ONNX: export only these agents (NAME[@VERSION]); "
                                    "default: every agent trained on this plant."),
    as_json: bool = JSON_OPT,
):
    """Export a plant as an FMU, or its residual models and agent policies as ONNX."""
    from phevcal.export.exporter import export

    man = export(plant, fmt.lower(), out, agents=agent or None, log=log)

    def human(m):
        typer.echo(f"exported {m['format']} of plant {m['plant']['ref']} to {m['out']}")
        for f in m["files"]:
            extra = f" max |onnx - original| {f['max_abs_error']:.2e}" if "max_abs_error" in f else ""
            typer.echo(f"  {f['file']} ({f['kind']}){extra}")
        if m["format"] == "fmu":
            typer.echo("  host needs: see README.txt in the output directory")

    emit(man, as_json, human)
