"""Agent strategies for the SIL controller process (RL-ECMS, conventional RL, ONNX policies)."""

from __future__ import annotations

from phevcal.errors import NotBuiltError


def make_agent_strategy(kind: str, ref: str, veh):
    raise NotBuiltError(f"strategy '{kind}:{ref}': agent policies are not wired into the SIL bench yet "
                        "(waiting for the agents room's artifact format)",
                        channel="--strategy", fix="use rule-based, ecms[:LAMBDA] or a-ecms for now")
