"""Benchmarks and quality tables: helpers run by hand, not tests.

``python -m mhe_qp.scenarios.benchmarks.quality_estimate`` prints the default quality of
``mhe-qp estimate``; ``python -m mhe_qp.scenarios.benchmarks.bench_estimate`` its throughput.
"""
