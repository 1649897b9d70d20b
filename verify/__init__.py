"""Sim-to-sim verification of exported controllers in Drake (never imports Warp or Newton)."""
