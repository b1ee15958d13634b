"""How a run is looked at: rerun's native viewer as a process and the web viewer's server. May import
`navsim.support` and `navsim.engine`; never a backend, report, service, train or the command line."""
