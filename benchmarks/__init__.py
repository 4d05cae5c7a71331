"""Speed and memory benchmarks; run each as a module, e.g. `python -m benchmarks.sim`."""
