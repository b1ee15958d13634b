"""RxR-CE's instruction fields (the RxR_VLNCE_v0 layout of Ku et al. 2020, arXiv:2010.07954, as
VLN-CE ships it): the language codes, the timed words, and choosing episodes by language.

A guide file is `{split}/{split}_guide.json.gz`: VLN-CE episodes whose `instruction` also has
`instruction_id`, `language`, `annotator_id`, `edit_distance` and `timed_instruction` (one
`{word, start_time, end_time}` per spoken word; RxR leaves the times of some words out or NaN).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, field_validator

from scenes.errors import InputError

#: the languages of RxR's instructions
LANGUAGES = ("en-IN", "en-US", "hi-IN", "te-IN")
#: the key an episode's record (results, counts) gives an episode without a language: R2R's
NO_LANGUAGE = "-"

#: RxR-Habitat's task limits (VLN-CE's habitat_extensions/config/rxr_vlnce_*_task.yaml): success within
#: SUCCESS_DISTANCE of the goal, at most MAX_EPISODE_STEPS actions, a forward action moving this far
RXR_SUCCESS_DISTANCE_M = 3.0
RXR_MAX_ACTIONS = 500
RXR_FORWARD_STEP_M = 0.25

#: a time in seconds from the start of the guide's recording; RxR writes NaN for some words
Seconds = Annotated[float, Field(strict=True)]


def check_language(code: str) -> str:
    """The code itself, or ValueError listing the known codes."""
    if code not in LANGUAGES:
        raise ValueError(f"unknown language {code!r} (known: {', '.join(LANGUAGES)})")
    return code


class TimedWord(BaseModel):
    """One spoken word of `timed_instruction`; other keys are kept."""

    model_config = ConfigDict(strict=True, extra="allow", frozen=True)

    word: str
    start_time: Seconds | None = None
    end_time: Seconds | None = None


class RxRInstructionFields(BaseModel):
    """The instruction fields RxR adds to R2R's `instruction_text`, each checked where present (an R2R
    file has none of them)."""

    model_config = ConfigDict(strict=True, extra="allow", frozen=True)

    instruction_id: int | str | None = None
    language: str | None = None
    annotator_id: int | str | None = None
    edit_distance: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)] | None = None
    timed_instruction: list[TimedWord] | None = None

    @field_validator("instruction_id", "annotator_id", mode="plain")
    @classmethod
    def _id(cls, v):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | str)):
            raise ValueError(f"expected an int or a string, got {type(v).__name__}")
        return v

    @field_validator("language", mode="plain")
    @classmethod
    def _language(cls, v):
        if v is None:
            return v
        if not isinstance(v, str):
            raise ValueError(f"expected a language code, got {type(v).__name__}")
        return check_language(v)


def parse_languages(languages: str | Sequence[str] | None) -> tuple[str, ...]:
    """`en-US,hi-IN` (or a sequence of codes) as a tuple of known codes; ValueError names an unknown or
    repeated one."""
    if isinstance(languages, str):
        languages = languages.split(",") if languages else ()
    codes = tuple(str(c).strip() for c in languages or ())
    for code in codes:
        check_language(code)
    repeated = [c for c, n in Counter(codes).items() if n > 1]
    if repeated:
        raise ValueError(f"languages repeat: {', '.join(repeated)}")
    return codes


def is_rxr(episodes: Iterable) -> bool:
    """The episodes are RxR's: at least one instruction names its language."""
    return any(e.language is not None for e in episodes)


def language_counts(languages: Iterable[str | None]) -> dict[str, int]:
    """Episodes per language, in LANGUAGES' order, those without one last under NO_LANGUAGE."""
    counts = Counter(NO_LANGUAGE if code is None else code for code in languages)
    return {code: counts[code] for code in (*LANGUAGES, NO_LANGUAGE) if counts[code]}


def select_languages(episodes: Sequence, languages: Sequence[str], source: str) -> list:
    """The episodes in one of `languages` (all of them when none is given), in their order; InputError
    when a language asked for has no episode, naming what the source has."""
    if not languages:
        return list(episodes)
    counts = language_counts(e.language for e in episodes)
    missing = [code for code in languages if code not in counts]
    if missing:
        has = ", ".join(f"{code} {n}" for code, n in counts.items())
        raise InputError(
            f"{source}: no episode in language {', '.join(missing)} (field 'instruction.language'; "
            f"the episodes by language: {has})"
        )
    return [e for e in episodes if e.language in languages]
