"""Many episodes: the evaluation spec, the batch runner and its backends (local processes, navigator
servers, Ray), preflight checks, the crash-safe results store, datasets, navigator variants and the
fidelity stage's replays. May import `navsim.engine` and `navsim.support`; never report, view, service,
train or the command line."""
