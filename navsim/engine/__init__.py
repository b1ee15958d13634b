"""One episode: the world (scene + robot + camera), the episode loop, its metrics and trace, and what
it leaves as it ends (a rerun recording, an MP4). May import scenes, locomotion, vla_bridge and
`navsim.support`; never run, report, view, service, train or the command line. Nothing is imported here,
so a module pays only for what it uses."""
