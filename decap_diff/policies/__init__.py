"""Policies: plain-torch actors (``networks``), rsl_rl extraction (``rsl``) and the policy bundle (``bundle``).

Submodules are imported explicitly; ``bundle`` and ``networks`` need only torch and numpy, ``rsl`` needs rsl_rl.
"""
