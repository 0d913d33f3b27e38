"""Load an episode trace of a run folder and plot the sum rate and the UAV path.

python examples/03_load_a_trace.py runs/<run>/traces/ppo_seed10000.npz
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

path = sys.argv[1] if len(sys.argv) > 1 else "runs/example/traces/centroid_seed10000.npz"
t = np.load(path)
n_slots, n_users = t["rate_bps"].shape
print(f"{path}: {n_slots} slots, {n_users} users, H = {float(t['altitude_m'])} m")

# Recompute each user's rate from the trace as its CSI mode says (README, "Traces"):
# S(g) = b log2(1 + p beta g / (b N0)); mean: S(1), instantaneous: S(|g|^2),
# statistical: planned = S(1), delivered = min(planned, S(|g|^2)).
csi = str(t["csi"]) if "csi" in t.files else "instantaneous"  # traces before issue 11
b, p = t["bandwidth_hz"], t["power_w"]


def shannon(g: np.ndarray) -> np.ndarray:
    snr = p * t["pathloss_gain"] * g / np.maximum(b * t["noise_psd_w_per_hz"], 1e-300)
    return np.where(b > 0, b * np.log2(1 + snr), 0.0)


planned = t["planned_rate_bps"] if "planned_rate_bps" in t.files else t["rate_bps"]
plan_gain = t["fading_power"] if csi == "instantaneous" else np.ones_like(t["fading_power"])
print(
    f"CSI mode {csi}; planned <= Shannon everywhere:",
    bool((planned <= shannon(plan_gain) * (1 + 1e-4) + 1).all()),
)
if csi == "statistical":
    want = np.minimum(planned, shannon(t["fading_power"]))
    print(
        "delivered = min(planned, Shannon on |g|^2):",
        bool(np.allclose(t["rate_bps"], want, rtol=1e-4, atol=1.0)),
        f"; outage share {t['outage'].mean():.3f}",
    )

fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
ax1.plot(t["rate_bps"].sum(1) / 1e6)
ax1.set(xlabel="slot", ylabel="sum rate [Mbps]", title="throughput")
ax2.plot(t["user_xy"][:, :, 0], t["user_xy"][:, :, 1], lw=0.6, color="0.6")
ax2.plot(t["uav_xy"][:, 0, 0], t["uav_xy"][:, 0, 1], color="red", label="UAV")
ax2.set(xlim=(0, t["area_m"][0]), ylim=(0, t["area_m"][1]), aspect="equal", title="paths")
ax2.legend()
fig.tight_layout()
fig.savefig("trace.png", dpi=100)
print("wrote trace.png")
