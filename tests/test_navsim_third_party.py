"""Third-party output during a run: progress bars off and each distinct warning once, unless verbose."""

from __future__ import annotations

import io
import logging
import os
import uuid

import pytest
from transformers.utils import logging as hf_logging

from navsim.support import third_party


@pytest.fixture
def bars_restored(monkeypatch):
    monkeypatch.setenv(third_party.VERBOSE_ENV, "0")  # restored afterwards, whatever a test sets
    for name in third_party.QUIET_ENV:
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    yield
    hf_logging.enable_progress_bar()


def test_a_run_turns_third_party_progress_bars_off(bars_restored):
    third_party.choose_output()
    assert os.environ["HF_HUB_DISABLE_PROGRESS_BARS"] == "1", "spawned workers inherit it"
    assert not hf_logging.is_progress_bar_enabled(), "and in this process, where transformers is imported"


def test_a_verbose_run_keeps_them(bars_restored):
    hf_logging.enable_progress_bar()
    third_party.choose_output(verbose_run=True)
    assert os.environ[third_party.VERBOSE_ENV] == "1" and "HF_HUB_DISABLE_PROGRESS_BARS" not in os.environ
    assert hf_logging.is_progress_bar_enabled()


@pytest.fixture
def transformers_output():
    """What transformers' loggers write, through a handler of the library's root logger (as its own)."""
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    root = hf_logging._get_library_root_logger()
    root.addHandler(handler)
    yield stream
    root.removeHandler(handler)


@pytest.mark.parametrize(("verbose", "repeats_shown"), [(False, 1), (True, 3)])
def test_each_distinct_transformers_warning_is_said_once_unless_verbose(
    verbose, repeats_shown, transformers_output, monkeypatch
):
    monkeypatch.setenv(third_party.VERBOSE_ENV, "1" if verbose else "0")
    third_party.warn_once_per_message()
    third_party.warn_once_per_message()  # installed once however often it is called
    log = hf_logging.get_logger("transformers.models.once_test")
    notice, other = f"a notice {uuid.uuid4()}", f"another notice {uuid.uuid4()}"
    for _ in range(3):
        log.warning(notice)
    log.warning(other)
    written = transformers_output.getvalue()
    assert written.count(notice) == repeats_shown and written.count(other) == 1
