"""Repository tooling that is not part of the package: the install lock."""
