"""Speed and memory benchmarks; run each as a module, e.g. `python -m benchmarks.sim [--record results/bench_sim.json]`."""
