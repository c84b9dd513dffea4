"""The benchmark harness: sweep specs, the results store, executors, sweeps and reports."""
