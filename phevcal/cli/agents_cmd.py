"""CLI group: phevcal agents -- list and show trained agents (artifacts/agents/<name>/v<N>/)."""

from __future__ import annotations

import json

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors

app = typer.Typer(help="Trained agents (RL-ECMS, conventional RL).", no_args_is_help=True)


def _manifests():
    from phevcal import refs
    root = refs.kind_root("agents")
    if not root.is_dir():
        return []
    out = []
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        for v in refs.versions("agents", d.name):
            p = d / f"v{v}" / "manifest.json"
            try:
                m = json.loads(p.read_text())
            except (OSError, ValueError):
                continue
            out.append({"name": d.name, "version": f"v{v}", "path": str(p.parent), "strategy": m.get("strategy"),
                        "tau": m["config"].get("tau"), "seed": m["config"].get("seed"), "cycle": m["config"].get("cycle"),
                        "episodes": m.get("episodes_trained"), "plant": m["plant"].get("ref"),
                        "plant_sha256": m["plant"].get("sha256")})
    return out


@app.command("list")
@handle_errors
def list_(as_json: bool = JSON_OPT):
    """List every agent version with its strategy, tau, seed, training cycle and plant."""
    rows = _manifests()

    def human(r):
        for a in r["agents"]:
            typer.echo(f"{a['name']}@{a['version']}  {a['strategy']:7s} tau={a['tau']} seed={a['seed']} "
                       f"cycle={a['cycle']} episodes={a['episodes']} plant={a['plant']}")
    emit({"agents": rows}, as_json, human)


@app.command("show")
@handle_errors
def show(ref: str = typer.Argument(..., help="NAME, NAME@vN or path"), as_json: bool = JSON_OPT):
    """Show one agent's manifest and learning curve."""
    from phevcal import refs
    d = refs.resolve("agents", ref)
    man = json.loads((d / "manifest.json").read_text())
    curve = json.loads((d / "learning_curve.json").read_text())
    emit({"path": str(d), "manifest": man, "learning_curve": curve}, as_json)
