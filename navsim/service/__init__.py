"""`navsim serve`: evaluation jobs over HTTP, persisted in SQLite, each run by the same `run_eval` the
command line uses. `navsim.service.app.create_app(ServiceConfig(...))` builds the FastAPI app; nothing is
imported here, so that `navsim` commands that do not serve start fast."""
