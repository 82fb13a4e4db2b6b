"""A study's name names folders (runs/<name>/, reports/<name>/): the guard takes the whole name,
not a prefix of it. Every bad name here begins with a character the guard allows, so only a
check of the whole name refuses it (study.pipeline.check_study_name)."""

from __future__ import annotations

import pydantic
import pytest

from study.pipeline import MAX_NAME_LENGTH, StudyConfig, check_study_name

BAD = [
    "a/../../x",     # climbs out of runs/
    "a/b",           # a sub-folder
    "quick/",        # a trailing separator
    "a\\..\\x",      # Windows' separator
    "a b",           # a space
    "a\n",           # a trailing newline (a `$` anchor would let it through)
    "a\nb",
    "a:b",
    "a*",
    "a?",
    "a\x00b",        # NUL ends a C string
    "aé",            # letters beyond ASCII
    "run~1",
    "a%2e%2e",
    "a..\x7f",
]

GOOD = ["a", "Z", "0", "quick", "paper-2024", "run_1.2", "a..b", "a.", "x" * MAX_NAME_LENGTH]


@pytest.mark.parametrize("name", BAD)
def test_a_bad_name_with_an_allowed_first_character_is_refused(name):
    assert name[0].isascii() and name[0].isalnum()
    with pytest.raises(ValueError, match=r"must be letters, digits, '_', '-' or '\.' "
                                         r"\(it names a folder\)"):
        check_study_name(name)
    with pytest.raises(pydantic.ValidationError, match="it names a folder"):
        StudyConfig(name=name)


@pytest.mark.parametrize("name", ["", ".", "..", "-a", "_a", ".hidden", "/etc"])
def test_a_bad_first_character_is_refused(name):
    with pytest.raises(ValueError, match="it names a folder"):
        check_study_name(name)


@pytest.mark.parametrize("name", GOOD)
def test_good_names_pass_unchanged(name):
    assert check_study_name(name) == name
    assert StudyConfig(name=name).name == name


def test_the_length_limit_is_a_hundred_characters():
    assert MAX_NAME_LENGTH == 100
    assert check_study_name("n" * 100) == "n" * 100
    with pytest.raises(ValueError, match="is 101 characters long, more than 100"):
        check_study_name("n" * 101)
