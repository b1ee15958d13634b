"""What a finished run leaves: the comparison tables and plots (`tables`), top-down maps and the run's
MP4 videos. Reads a run folder through `navsim.run.results`, datasets and variants, and may re-render with
`navsim.engine`; never imports a backend (runner, tasks, navigator servers, Ray), view, service, train or
the command line."""
