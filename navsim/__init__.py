"""The evaluation engine, in rooms that import downwards only:

    support/   process helpers every room may use (child lifetime, third-party output, rerun processes)
    engine/    one episode: world, episode loop, metrics, trace, rerun recording, episode video
    run/       many episodes: the spec, tasks, backends (local, navigator servers, Ray), results, variants
    report/    what a finished run leaves: tables, plots, top-down maps, the run's videos
    view/      how a run is looked at: rerun's native viewer and the web viewer
    train/     the reference VLA's training (uses the engine)
    service/   `navsim serve`: runs over HTTP
    api.py     the Python API (`from navsim.api import EvalSpec, run_eval`)
    cli/       the `navsim` command, one module per command group

tests/test_navsim_rooms.py holds the table of what each room may import. Nothing is imported here."""
