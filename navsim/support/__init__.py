"""What every room may use and which imports nothing of navsim: child-process lifetime, third-party
output, command-line argument types."""
