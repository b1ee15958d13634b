"""The evaluation engine: worlds, episodes, metrics, crash-safe results, batch runs, recordings, reports."""
