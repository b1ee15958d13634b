"""What every room may use and which imports nothing else of navsim: child-process lifetime, third-party
output, rerun as a child process, command-line argument types."""
