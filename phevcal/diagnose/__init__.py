"""phevcal diagnose: residual -> candidate causes -> declared effect -> re-evaluation (the closed loop).

``core.diagnose(evaluate, effects0, cfg)`` runs the loop over an evaluator; ``library`` builds the
generic candidate terms; ``search`` ranks, refines and fits them; ``statement`` names them.
"""
