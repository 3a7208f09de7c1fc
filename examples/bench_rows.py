"""Benchmark: one evaluation of the stacked HOCBF rows of the paper's 2-link model.

Prints the median and p99 time per call of ``rows`` (a) compiled C called from
Python through cffi with bound buffers, (b) the same through the convenience
``__call__`` (dict in, dict out), (c) the CasADi ``Function`` called from Python,
and, as a baseline measured in the same run, (d) an empty Python call; then the
time to generate + compile the model from scratch in a fresh directory.

Each sample times a batch of calls and divides by the batch size (one call of
~0.2 us is below the resolution of a single timer read); the median and p99 are
over samples. The last line is one JSON object with every number.

    python examples/bench_rows.py [--samples 2000] [--batch 200]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np

from cogsym import build_model, load, paper_2link


def per_call_us(fn, samples: int, batch: int) -> np.ndarray:
    out = np.empty(samples)
    for i in range(samples):
        t0 = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        out[i] = (time.perf_counter_ns() - t0) / batch / 1e3
    return out


def stats(us: np.ndarray) -> dict[str, float]:
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99))}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=200)
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        model = build_model(paper_2link())
        t_model = time.perf_counter() - t0
        loaded = load(model, build_dir=tmp)
        t_total = time.perf_counter() - t0
        assert not loaded.build.reused
        x = np.array([0.3, 0.5, 0.1, -0.2, 0.8, 0.7])
        rows = loaded["rows"]
        call = rows.bind()
        call.inputs["x"][:] = x
        call.inputs["alpha"][:] = 0.4
        call.inputs["tau_h_max"][:] = 1.0
        kwargs = dict(x=x, alpha=0.4, c_task=0.0, f_int=0.0, tau_h_max=1.0)
        cas = model.function("rows")

        def empty():
            pass

        res = {
            "rows_cffi_bound": stats(per_call_us(call, args.samples, args.batch)),
            "rows_cffi_dict": stats(per_call_us(lambda: rows(**kwargs), max(args.samples // 10, 10), max(args.batch // 10, 1))),
            "rows_casadi_function": stats(per_call_us(lambda: cas(x, 0.4, 0.0, 0.0, 1.0), max(args.samples // 10, 10), max(args.batch // 10, 1))),
            "python_empty_call": stats(per_call_us(empty, args.samples, args.batch)),
            "derive_s": t_model,
            "derive_generate_compile_s": t_total,
            "compile_only_s": loaded.build.seconds,
        }
        call()
        names = cas.name_out()

        def flat(values) -> np.ndarray:
            return np.concatenate([np.asarray(values[k], float).ravel(order="F") for k in names])

        paths = {"cffi bound": flat(call.outputs), "cffi dict": flat(rows(**kwargs)),
                 "casadi": flat(dict(zip(names, cas(x, 0.4, 0.0, 0.0, 1.0))))}
        ref = paths["casadi"]
        res["paths_max_rel_diff"] = max(float(np.max(np.abs(v - ref)) / max(1.0, float(np.max(np.abs(ref)))))
                                        for v in paths.values())
    print("rows evaluation of paper_2link (per call; median / p99 over samples of batched calls)")
    for key in ("rows_cffi_bound", "rows_cffi_dict", "rows_casadi_function", "python_empty_call"):
        print(f"  {key:<22} {res[key]['median_us']:8.3f} us  p99 {res[key]['p99_us']:8.3f} us")
    print(f"  derive {res['derive_s']:.3f} s; derive + generate + compile {res['derive_generate_compile_s']:.2f} s")
    print(f"  the three paths' rows differ by {res['paths_max_rel_diff']:.1e} of their largest entry")
    print(json.dumps({k: v for k, v in res.items()}, sort_keys=True))
    return res


if __name__ == "__main__":
    main()
