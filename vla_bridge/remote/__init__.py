"""Navigators over the network: our HTTP/JSON protocol and NaVILA-Bench's length-prefixed TCP protocol."""
