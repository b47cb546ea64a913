"""The virtual test vehicle (``phevcal synth``): a chassis dyno with a true vehicle that differs
from the nominal model, pluggable undeclared effects and a sensor model.

    from phevcal import synth
    res = synth.drive("wltc", effects=["mypkg.effects:enrichment"], cold_start=True, seed=1)
    synth.write(res, "wltc_cold.parquet")

See :mod:`phevcal.synth.plugins` for the effect signature and docs/CONTRACTS.md ("effects").
Only tests and the sample-data script import this package (docs/ARCHITECTURE.md §2).
"""

from phevcal.synth.drive import SynthResult, drive, summarize, write  # noqa: F401
from phevcal.synth.plugins import load_effect, load_effects  # noqa: F401
