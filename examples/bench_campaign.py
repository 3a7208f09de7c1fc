"""Campaign throughput: the plain single-process loop against Dask with 1 and 2 workers, one run.

The same seeded sample of ``--runs`` runs of a campaign file (default: the safety
campaign, examples/campaigns/safety.toml) is run ``--repeats`` times in each of three
ways, interleaved so that the machine's drift hits all three alike:

- plain: ``run_campaign(workers=0)``, every batch in this process, no Dask;
- dask-1 / dask-2: a LocalCluster of 1 / 2 worker processes (its start included).

Each is timed end to end into a fresh directory (rows written, no report), with the
build compiled beforehand and each way loading it afresh. Printed: runs/s per way
(median over the repeats), Dask's overhead at 1 worker against the plain loop, the
speed-up at 2 workers, and the time 10^4 runs take at 2 workers at that rate. The last
line is one JSON object.

    python examples/bench_campaign.py [--runs 1000] [--repeats 3] [--campaign FILE.toml]
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import tempfile
from pathlib import Path

from cogsym import campaign_from_dict, campaign_model, forget_campaign_models, read_toml, run_campaign

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--campaign", type=Path, default=ROOT / "examples" / "campaigns" / "safety.toml")
    ap.add_argument("--runs", type=int, default=1000, help="runs sampled from the campaign (default 1000)")
    ap.add_argument("--repeats", type=int, default=3, help="times each way is run (default 3)")
    ap.add_argument("--build-dir", type=Path, default=None, help="where builds live (default: cogsym.default_build_dir())")
    args = ap.parse_args(argv)
    data = read_toml(args.campaign)
    data["campaign"] = data["campaign"] | {"samples": args.runs, "seed": 1}
    camp = campaign_from_dict(data, {}, name=args.campaign.stem, source=args.campaign)
    specs = camp.runs()
    for spec in {s["params"]: s for s in specs}.values():  # compile every build once, before any timing
        campaign_model(spec["model"], json.loads(spec["params"]), args.build_dir, "c")
    ways = {"plain": 0, "dask-1": 1, "dask-2": 2}
    rates: dict[str, list[float]] = {w: [] for w in ways}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for way, workers in ways.items():
                forget_campaign_models()  # every way loads its builds itself
                s = run_campaign(camp, Path(tmp) / f"{way}-{rep}", workers=workers, build_dir=args.build_dir,
                                 stream=io.StringIO(), report=False)
                assert s.complete and s.ran == len(specs), (way, s)
                rates[way].append(s.runs_per_s)
                print(f"  repeat {rep + 1}: {way:<7} {s.ran} runs in {s.wall_s:6.2f} s = {s.runs_per_s:6.1f} runs/s"
                      f"  ({s.errors} errors)", flush=True)
    med = {w: statistics.median(v) for w, v in rates.items()}
    overhead = med["plain"] / med["dask-1"] - 1.0
    ten_k = 1e4 / med["dask-2"]
    print(f"\n{args.campaign.name}: {len(specs)} runs sampled, median of {args.repeats} repeats each (runs/s):")
    print("| way | runs/s (median) | all repeats |\n|---|---|---|")
    for w in ways:
        print(f"| {w} | {med[w]:.1f} | {', '.join(f'{v:.1f}' for v in rates[w])} |")
    print(f"\nDask overhead at 1 worker against the plain loop: {100 * overhead:+.1f}% (target <= 20%)")
    print(f"speed-up at 2 workers: x{med['dask-2'] / med['plain']:.2f} over the plain loop")
    print(f"10^4 runs at 2 workers: {ten_k:.0f} s = {ten_k / 60:.1f} min at this rate (target <= 5 min)")
    result = {"runs": len(specs), "repeats": args.repeats, **{f"{w.replace('-', '')}_runs_per_s": med[w] for w in ways},
              "dask1_overhead": overhead, "ten_thousand_runs_s": ten_k}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
