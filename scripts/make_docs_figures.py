"""Regenerate the README's pictures in docs/img/ from the presets:

    PYTHONPATH=src python scripts/make_docs_figures.py [--out docs/img] [--runs 40]

paper-1, paper-2 and paper-3 (seed 0): trajectory, states (and observer); a monte-carlo
campaign (seed 1): trajectories, metrics, conditions. Deterministic: the same code gives the
same figures."""

import argparse
from pathlib import Path

from usbl_homing.io import plots
from usbl_homing.campaigns.campaign import run_campaign
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import load_scenario

RUN_PRESETS = ("paper-1", "paper-2", "paper-3")
DPI = 100


def save(fig, path):
    fig.savefig(path, dpi=DPI, metadata={"Software": None})  # no version stamp: stable bytes
    plots.close(fig)
    print(path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "img"))
    ap.add_argument("--runs", type=int, default=40, help="runs of the monte-carlo campaign")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in RUN_PRESETS:
        traj = simulate(load_scenario(name), seed=0)
        for kind, fig in plots.run_figures(traj).items():
            save(fig, out / f"{name}-{kind}.png")
    res = run_campaign("monte-carlo", args.runs, seed=1, progress=False)
    for kind, fig in plots.campaign_figures(res).items():
        save(fig, out / f"monte-carlo-{kind}.png")


if __name__ == "__main__":
    main()
