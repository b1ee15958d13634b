"""Third-party output during a run: the progress bars of transformers and huggingface_hub off, and each
distinct transformers warning said once per process (a processor may warn at every call), unless the run
is verbose (`navsim --verbose`, or VERBOSE_ENV=1). Chosen at an entry point through the environment, so
that spawned workers inherit it and transformers reads it when first imported."""

from __future__ import annotations

import logging
import os
import sys

#: set to 1 for every third-party bar and warning (as --verbose)
VERBOSE_ENV = "NAVSIM_VERBOSE"
#: the environment that turns third-party progress bars off (a user's own setting wins)
QUIET_ENV = {"HF_HUB_DISABLE_PROGRESS_BARS": "1"}


def verbose() -> bool:
    return os.environ.get(VERBOSE_ENV, "") not in ("", "0")


def choose_output(verbose_run: bool = False) -> None:
    """At an entry point: verbose if asked (here or by VERBOSE_ENV), else third-party bars off, also in
    this process where transformers was imported already."""
    if verbose_run:
        os.environ[VERBOSE_ENV] = "1"
    if verbose():
        return
    for name, value in QUIET_ENV.items():
        os.environ.setdefault(name, value)
    if "huggingface_hub" in sys.modules:
        from huggingface_hub.utils import disable_progress_bars

        disable_progress_bars()
    if "transformers" in sys.modules:
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()


class _OncePerMessage(logging.Filter):
    """Passes a warning the first time its logger logs its text, drops the repeats."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[tuple[str, str]] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if verbose() or record.levelno < logging.WARNING or record.levelno >= logging.ERROR:
            return True
        key = (record.name, str(record.msg))
        if key in self.seen:
            return False
        self.seen.add(key)
        return True


def warn_once_per_message() -> None:
    """Each distinct transformers warning once in this process, unless verbose; called where a model
    navigator was built (transformers is imported by then)."""
    if verbose() or "transformers" not in sys.modules:
        return
    from transformers.utils import logging as hf_logging

    for handler in hf_logging._get_library_root_logger().handlers:
        if not any(isinstance(f, _OncePerMessage) for f in handler.filters):
            handler.addFilter(_OncePerMessage())
