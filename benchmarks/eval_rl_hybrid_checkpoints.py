"""Diagnosis for the control README (not a selection rule): drive EVERY kept checkpoint of an agent
trained with --keep-checkpoints on a test cycle, to see whether the policy class reaches a better
figure than the validation rule's choice. The test cycle decides nothing here.

    python3 benchmarks/eval_rl_hybrid_checkpoints.py --plant sample-hybrid --agent hyb-rlecms128-ckpt [--cycle wltc]

Prints one JSON document: per checkpoint (after episode N) the WLTC final SOC, fuel and SOC-corrected
fuel, engine starts, and which checkpoint the validation rule kept.
"""
from __future__ import annotations

import argparse
import json
import re

from phevcal import refs
from phevcal.env.agents import Policy, algo_class, load_agent
from phevcal.evaluate.compare import evaluate
from phevcal.evaluate.plants import load_plant


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plant", required=True)
    ap.add_argument("--agent", required=True)
    ap.add_argument("--cycle", default="wltc")
    a = ap.parse_args()
    handle = load_plant(a.plant)
    path = refs.resolve("agents", a.agent)
    kept = load_agent(path, handle)                    # refuses an agent of another plant
    algo = kept.manifest.get("config", {}).get("algo", "td3")
    zips = sorted((path / "checkpoints").glob("after-*.zip"), key=lambda p: int(re.findall(r"\d+", p.stem)[0]))
    pols = []
    for z in zips:
        man = dict(kept.manifest, ref=str(z))
        pols.append(Policy(algo_class(algo).load(z, device="cpu"), man))
    res = evaluate(handle, a.cycle, ["rl-ecms"], agents={"rl-ecms": pols})
    rows = [{"after_episode": int(re.findall(r"\d+", r["agent"].rsplit("/", 1)[-1])[0]),
             **{k: r[k] for k in ("final_soc_frac", "fuel_l", "fuel_l_per_100km", "corrected_fuel_l_per_100km",
                                  "engine_starts", "unmet_demand_steps", "limit_violation_steps")}}
            for r in res["results"]]
    print(json.dumps({"agent": str(path), "cycle": a.cycle, "plant": handle.identity(),
                      "kept_after_episode": (kept.manifest.get("selected") or {}).get("after_episode"),
                      "checkpoints": rows}, indent=1))


if __name__ == "__main__":
    main()
