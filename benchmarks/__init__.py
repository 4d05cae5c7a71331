"""Speed and memory benchmarks (timings only; what succeeds is measured by `spiroflow` subcommands).

Run each as a module, e.g. `python -m benchmarks.sim [--record results/bench_sim.json]`.
"""
