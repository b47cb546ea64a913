"""``phevcal export``: a plant's residual models and its agents' policies as ONNX; the plant as an FMU.

Everything is written into a temporary directory beside ``--out`` and renamed at the end, so an
export is complete or absent; an existing ``--out`` is refused. Every ONNX file is checked against
its original with onnxruntime before the export is accepted (max |difference| <= 1e-5 on seeded
inputs drawn around the training scaler / over the observation box), and the errors are recorded
in ``manifest.json``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.hashing import sha256_file

ONNX_TOL = 1e-5
FMU_MODEL = "PhevcalPlant"


def _agents_for(handle, names=None) -> list[Path]:
    from phevcal import refs

    if names:
        return [refs.resolve("agents", n) for n in names]
    root = refs.kind_root("agents")
    out = []
    if not root.is_dir():
        return out
    for d in sorted(root.iterdir()):
        for v in refs.versions("agents", d.name):
            p = d / f"v{v}"
            try:
                man = json.loads((p / "manifest.json").read_text())
            except (OSError, ValueError):
                continue
            if man.get("plant", {}).get("sha256") == handle.sha256:
                out.append(p)
    return out


def _residuals(handle) -> dict:
    if handle.kind != "artifact":
        return {}
    from phevcal.residual.model import ResidualModel

    root = Path(handle.meta["path"]) / "residual"
    if not root.is_dir():
        return {}
    return {d.name: ResidualModel.load(d) for d in sorted(root.iterdir()) if (d / "spec.json").exists()}


def export_onnx(handle, tmp: Path, *, agents=None, seed: int = 0, log=None) -> dict:
    import onnx

    from phevcal.env.agents import load_agent
    from phevcal.export.onnx_export import policy_errors, policy_to_onnx, residual_max_error, residual_to_onnx

    log = log or (lambda m: None)
    rng = np.random.default_rng(seed)
    files = []
    heat = "physics"
    if handle.kind == "artifact":
        pj = Path(handle.meta["path"]) / "physics" / "plant.json"
        heat = json.loads(pj.read_text()).get("coolant_heat", "physics") if pj.exists() else "physics"
    for target, rm in _residuals(handle).items():
        est = rm.estimator
        model = residual_to_onnx(est, target=target, unit=rm.unit, features=rm.features, gated=rm.gated)
        W = est.x_mean_ + est.x_std_ * rng.normal(size=(256, est.n_history_, est.n_channels_))
        err = residual_max_error(model, est, W)
        if not err <= ONNX_TOL:
            raise PhevcalError(f"ONNX of residual model '{target}' differs from the original by {err:.2e}",
                               channel=target, fix="report this: the exporter does not reproduce this model")
        name = f"residual_{target}.onnx"
        onnx.save(model, str(tmp / name))
        files.append({"file": name, "kind": "residual", "target": target, "family": est.family,
                      "features": rm.features, "n_history": rm.n_history, "unit": rm.unit, "gated": rm.gated,
                      "max_abs_error": err, "check": "256 seeded windows around the training scaler"})
        if target == "fuel" and heat == "corrected_fuel":
            files[-1]["coolant_heat"] = ("corrected_fuel: the plant heats its coolant with its corrected fuel -- feed "
                                         "this step's correction (m - m^a, engine running, after the clip at 0) back "
                                         "as burnt fuel into the next step's engine heat balance "
                                         "(PhysicsPlant.step heat_fuel_gps)")
        log(f"export: {name} ({est.family}, M={rm.n_history}) max |onnx - original| = {err:.2e}")
    for p in _agents_for(handle, agents):
        pol = load_agent(p, handle)  # refuses an agent trained on another plant
        man = dict(pol.manifest, ref=f"{p.parent.name}@{p.name}")
        model = policy_to_onnx(pol, man)
        obs = rng.uniform(-2.0, 2.0, size=(256, int(man["observation_dim"])))
        half = 0.5 * (float(man["action_high"]) - float(man["action_low"]))
        err, rel = policy_errors(model, pol, obs, half)
        if not rel <= ONNX_TOL:
            raise PhevcalError(f"ONNX of agent '{man['ref']}' differs from the original by {err:.2e} "
                               f"({rel:.2e} of the action half-range)", channel=man["ref"],
                               fix="report this: the exporter does not reproduce this policy")
        name = f"policy_{p.parent.name}_{p.name}.onnx"
        onnx.save(model, str(tmp / name))
        files.append({"file": name, "kind": "policy", "agent": man["ref"], "strategy": man["strategy"],
                      "observation_dim": man["observation_dim"], "max_abs_error": err, "max_normalised_error": rel,
                      "check": "256 seeded observations uniform in [-2, 2]; |d| / action half-range <= 1e-5 "
                               "(the actor's [-1, 1] output space)"})
        log(f"export: {name} ({man['strategy']}) max |onnx - original| = {err:.2e} "
            f"({rel:.2e} of the action half-range)")
    if not files:
        raise PhevcalError(f"plant '{handle.ref}' has no residual models and no agents to export as ONNX",
                           channel="--plant", fix="export a hybrid plant artifact, or train an agent on this plant "
                                                   "(phevcal train-agent), or use --format fmu")
    return {"files": files}


FMU_HOST_NOTE = (
    "This FMU (FMI 2.0 co-simulation, built with pythonfmu) runs phevcal inside the host's Python: "
    "the host needs a 64-bit Linux or Windows build of the FMU's platform, CPython >= 3.11 on its "
    "library path (the FMU loads libpython), and the packages pythonfmu and phevcal (with numpy, "
    "scipy, pydantic, scikit-learn, skops and torch for residual models) importable in that Python. "
    "The plant (vehicle parameters, effects, residual models) travels inside the FMU under resources/; "
    "no file outside it is read. Step size: a multiple of the plant step (1 s).")


def export_fmu(handle, tmp: Path, *, log=None) -> dict:
    from pythonfmu.builder import FmuBuilder

    log = log or (lambda m: None)
    build = tmp / ".build"
    build.mkdir()
    src = Path(__file__).with_name("fmu_slave.py")
    script = build / f"{FMU_MODEL}.py"
    shutil.copy(src, script)
    cfg = {"plant": "artifact" if handle.kind == "artifact" else handle.ref, "dt_s": 1.0,
           "plant_ref": handle.ref, "plant_sha256": handle.sha256}
    res = build / "res"
    res.mkdir()
    (res / "phevcal_fmu.json").write_text(json.dumps(cfg, indent=1))
    project = [res / "phevcal_fmu.json"]
    if handle.kind == "artifact":
        shutil.copytree(handle.meta["path"], res / "plant")
        project.append(res / "plant")
    elif handle.kind not in ("physics", "quasi-static"):
        raise PhevcalError(f"plant '{handle.ref}' cannot be exported as an FMU", channel="--plant",
                           fix="use physics, quasi-static or a plant artifact")
    fmu = FmuBuilder.build_FMU(script, dest=tmp, project_files=project, needsExecutionTool="false")
    shutil.rmtree(build)
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    variables = [{"name": v.name, "causality": v.causality, "type": v.type, "unit": getattr(v, "unit", None),
                  "description": v.description} for v in md.modelVariables]
    log(f"export: {fmu.name} ({len(variables)} variables)")
    return {"files": [{"file": fmu.name, "kind": "fmu", "fmi_version": md.fmiVersion, "model": md.modelName,
                       "variables": variables, "host_requirements": FMU_HOST_NOTE}]}


def export(plant_ref: str, fmt: str, out, *, agents=None, log=None) -> dict:
    from phevcal.atomic import atomic_dir
    from phevcal.sil.plants import plant_handle

    if fmt not in ("onnx", "fmu"):
        raise PhevcalError(f"unknown export format '{fmt}'", channel="--format", fix="use onnx or fmu")
    out = Path(out)
    if out.exists():
        raise PhevcalError("output directory exists", file=out, fix="choose a new --out directory (nothing was written)")
    handle = plant_handle(plant_ref)
    if handle.kind == "analytic":
        raise PhevcalError("the analytic bench plant is not exportable", channel="--plant",
                           fix="use physics, quasi-static or a plant artifact")
    with atomic_dir(out) as tmp:
        body = export_onnx(handle, tmp, agents=agents, log=log) if fmt == "onnx" else export_fmu(handle, tmp, log=log)
        for f in body["files"]:
            f["sha256"] = sha256_file(tmp / f["file"])
        man = {"format": fmt, "plant": handle.identity(), **body}
        (tmp / "manifest.json").write_text(json.dumps(man, indent=1, default=str))
        if fmt == "fmu":
            (tmp / "README.txt").write_text(FMU_HOST_NOTE + "\n")
    man["out"] = str(out)
    return man
