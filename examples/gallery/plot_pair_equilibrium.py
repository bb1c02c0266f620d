"""
Equilibria of the agonist–antagonist pair
=========================================

Two DLM bars in series, outer ends clamped. The reciprocal command R = (λ_ag − λ_ant)/2 sets
where the junction comes to rest (x = R without passive tissue); the co-activation command
C = L0 − (λ_ag + λ_ant)/2 sets how hard both muscles pull, F = Fmax·(exp(C/lc) − 1), without
moving it. The finite-element pair is solved statically for a few commands and set beside that
lumped theory: both co-activation levels put the junction at the same place.
"""

# %%
import numpy as np

from epcontrol.models import MusclePair, pair_theory
from epcontrol.plotting import pyplot

pair = MusclePair(n_length=4, n_width=1)  # a coarse pair, no passive tissue
L0 = pair.L0
rows = []
for C in (0.01, 0.02):
    for R in np.linspace(-0.006, 0.006, 5):
        lam = {"agonist": L0 - C + R, "antagonist": L0 - C - R}
        pair.equilibrate(lam)
        x_theory, _force = pair_theory(lam["agonist"], lam["antagonist"], L0=L0)
        rows.append((C, R, pair.displacement(), x_theory))
rows = np.array(rows)

# %%
plt = pyplot()
fig, ax = plt.subplots(figsize=(6, 3.5))
for C, style in ((0.01, dict(marker="o", ms=10, mfc="none")), (0.02, dict(marker="x", ms=7))):
    r = rows[rows[:, 0] == C]
    ax.plot(r[:, 1] * 1e3, r[:, 2] * 1e3, ls="none", label=f"FE, C = {C * 1e3:.0f} mm", **style)
ax.plot(rows[:5, 1] * 1e3, rows[:5, 3] * 1e3, "k-", lw=1, label="lumped theory x = R")
ax.set_xlabel("reciprocal command R (mm)")
ax.set_ylabel("junction displacement x (mm)")
ax.legend()
fig.tight_layout()
print(f"largest |x_FE - x_theory| = {np.abs(rows[:, 2] - rows[:, 3]).max() * 1e3:.2e} mm")
