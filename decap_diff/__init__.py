"""decap_diff: torque-based legged locomotion with Decaying Action Priors (Sood et al., IROS 2024).

Heavy dependencies (warp, newton, torch, pydrake, pxr, rerun) are imported inside submodules, so importing the
package itself is cheap.
"""

from __future__ import annotations

__version__ = "0.1.0"
