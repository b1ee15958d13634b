"""Live processes of this machine as /proc shows them (Linux), for tests that check what a run started or
left behind; stdlib only, so a probe in a fresh interpreter can import it too."""

from pathlib import Path


def alive(pid: int) -> bool:
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()  # a zombie has ended
    except OSError:
        return False


def children_of(pid: int, marker: bytes) -> list[int]:
    """Live processes whose parent is `pid` and whose command line holds `marker`."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes()
            status = (proc / "status").read_text()
        except OSError:
            continue
        if marker in cmdline and f"\nPPid:\t{pid}\n" in status and alive(int(proc.name)):
            found.append(int(proc.name))
    return found
