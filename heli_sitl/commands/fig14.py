"""`heli-sitl fig14`: the paper's Fig. 14 manoeuvre (pitch, then yaw: the angle reversal) beside the linear hover
model of Fig. 15's point; prints the numbers and saves a CSV and a PNG."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from heli_sitl.model import CHOICES, SimOptions


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="out/fig14", help="output folder (CSV and PNG), default out/fig14")
    p.add_argument("--params", default=None, help="params TOML (default params/ikarus_eco.toml)")
    p.add_argument("--flybar", default=SimOptions.flybar, choices=CHOICES["flybar"])


def main(args) -> int:
    from ..paper import fig14
    from ..params import ParamsError, load_params

    try:
        p = load_params(args.params)
    except ParamsError as exc:
        print(f"heli-sitl fig14: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"heli-sitl fig14: --out {out}: cannot create the folder ({exc.strerror or exc})", file=sys.stderr)
        return 2
    r = fig14(p, SimOptions(flybar=args.flybar))
    print(r.table())
    data = np.column_stack([r.t, np.degrees(r.euler_nonlinear), np.degrees(r.euler_linear),
                            np.vstack([r.delta, r.delta[-1:]])])
    header = ("t_s,phi_deg,theta_deg,psi_deg,phi_linear_deg,theta_linear_deg,psi_linear_deg,"
              "delta_o_rad,delta_phi_m,delta_theta_m,delta_psi_rad")
    np.savetxt(out / "fig14.csv", data[::10], delimiter=",", header=header, comments="", fmt="%.6g")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, e, title in ((axes[0], r.euler_nonlinear, "nonlinear model (Fig. 14)"),
                         (axes[1], r.euler_linear, "linearised about hover (Fig. 15's point)")):
        for k, name in enumerate(("phi", "theta", "psi")):
            ax.plot(r.t, np.degrees(e[:, k]), label=name)
        ax.set_title(title)
        ax.set_xlabel("t [s]")
        ax.grid(True)
    axes[0].set_ylabel("angle [deg]")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / "fig14.png", dpi=100)
    print(f"saved {out / 'fig14.csv'} and {out / 'fig14.png'}")
    return 0
