"""
The invariant characteristic of the λ model
===========================================

Feldman's λ model: a muscle produces force only when its length l exceeds the threshold λ*;
above it the force grows as F = Fmax·(exp(A/lc) − 1) with A = [l − λ* + µ·v]⁺. Lowering λ
shifts the whole curve towards shorter lengths: that shift is the central command.
"""

# %%
import numpy as np

from epcontrol.muscles import lambda_model
from epcontrol.plotting import pyplot

plt = pyplot()
length = np.linspace(0.07, 0.13, 300)  # m
fig, ax = plt.subplots(figsize=(6, 3.5))
for lam in (0.08, 0.09, 0.10, 0.11):
    force = lambda_model.invariant_characteristic(length, lam, lc=0.025, fmax=20.0)
    ax.plot(length * 1e3, force, label=f"λ* = {lam * 1e3:.0f} mm")
ax.set_xlabel("muscle length l (mm)")
ax.set_ylabel("active force F (N)")
ax.set_ylim(0, 40)
ax.legend()
fig.tight_layout()

# %%
# The static inverse, l = λ* + lc·ln(1 + F/Fmax), gives the length a load holds the muscle at:
print(f"{lambda_model.invariant_characteristic_length(10.0, 0.09, lc=0.025, fmax=20.0) * 1e3:.3f} mm")
