"""Benchmarks that print figures: `python -m rnnpose.bench {modules,train,data,solver}`.

Each sub-benchmark prints a readable table and one JSON line per figure (prefixed `BENCH `),
measured after warm-up, synchronised on CUDA, as the median (`modules`, `solver`) or the minimum
(`train`, as earlier figures of the project) of repeats.
"""
