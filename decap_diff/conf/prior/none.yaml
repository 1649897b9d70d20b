# Imitation rewards alone (no prior): the paper's baseline.
name: none
