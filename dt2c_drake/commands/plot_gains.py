"""``dt2c plot gains``: the PBVS gains k_l, Gamma_1, Gamma_2 and k_o (the paper's Fig. 2)."""

import argparse
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # a bare Figure renders a PNG with Agg, no GUI backend

from dt2c_drake.control import gains
from dt2c_drake.params import paper_params


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dt2c plot gains",
        description="Plot the adaptive PBVS gains of Sec. V-A (Fig. 2) with the Table II values.",
    )
    parser.add_argument(
        "--out", type=Path, default=Path("pbvs_gains.png"), help="output PNG (default: %(default)s)"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    p = paper_params().pbvs
    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 2)

    t = np.linspace(0.0, 6.0, 1201)
    ax = axes[0, 0]
    ax.plot(t, gains.k_l(t))
    ax.set(
        xlabel=r"$\|{}^C t_C\|$ [m]",
        ylabel=r"$k_l$",
        title=r"$k_l$ (quadratic, constant, hyperbolic)",
    )

    t = np.linspace(0.0, 1.3 * p.k_fl.t_max, 1201)
    ax = axes[0, 1]
    ax.plot(t, gains.gamma_1(t))
    for x in (p.k_fl.t_min, p.k_fl.t_low, p.k_fl.t_high, p.k_fl.t_max):
        ax.axvline(x, color="0.8", lw=0.8)
    ax.set(xlabel=r"$\|{}^C t_C\|$ [m]", ylabel=r"$\Gamma_1$", title=r"$\Gamma_1$")

    v = np.linspace(0.0, 1.3 * p.k_fl.v_max, 1201)
    ax = axes[1, 0]
    ax.plot(v, gains.gamma_2(v))
    for x in (p.k_fl.v_min, p.k_fl.v_low, p.k_fl.v_high, p.k_fl.v_max):
        ax.axvline(x, color="0.8", lw=0.8)
    ax.set(
        xlabel=r"$\|{}^C v_{C^*,FF}\|$ [m/s]",
        ylabel=r"$\Gamma_2$",
        title=rf"$\Gamma_2$ ($k_{{fl}} = \min(\Gamma_1 \Gamma_2, {p.k_fl.k_fl_max})$)",
    )

    theta = np.linspace(0.0, np.pi, 601)
    ax = axes[1, 1]
    ax.plot(np.rad2deg(theta), gains.k_o(theta))
    ax.set(xlabel=r"$\theta$ [deg]", ylabel=r"$k_o$", title=r"$k_o$")

    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
