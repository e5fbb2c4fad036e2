"""``core.methods.make_localizer``: each name ``--method`` accepts builds its own localizer with
the options given, the default is the default localizer, an unknown name is refused."""

from __future__ import annotations

import pytest

from roompose.core.localizer import Localizer
from roompose.core.methods import METHODS, make_localizer
from roompose.core.paper_localizer import PaperLocalizer
from roompose.core.room import Room, parse_room
from roompose.errors import ConfigError


def _box() -> Room:
    return parse_room({"format": "roompose.room/1", "name": "box",
                       "walls": [[[0, 0], [4, 0], [4, 3], [0, 3]]]})


def test_the_default_method_is_the_default_localizer_with_its_options() -> None:
    """No method named: the default ``Localizer``, built with the options passed (an unknown
    option name reaches it and is refused there, so options are not dropped on the way)."""
    loc = make_localizer(_box(), field_res=0.05)
    assert type(loc) is Localizer and loc.options.grid.field_res == 0.05
    with pytest.raises(ConfigError):
        make_localizer(_box(), no_such_option=1)


@pytest.mark.parametrize("method", ["bruteforce", "montecarlo", "sgd"])
def test_each_paper_method_builds_a_paper_localizer_of_that_method(method: str) -> None:
    """Each of the paper's baselines by its name, with the options passed through (``res``,
    ``seed``) and refused when unknown."""
    loc = make_localizer(_box(), method, res=0.05, seed=7)
    assert type(loc) is PaperLocalizer and loc.method == method and loc.seed == 7
    with pytest.raises(ValueError, match="unknown PaperLocalizer options: colour"):
        make_localizer(_box(), method, res=0.05, colour="red")


def test_an_unknown_method_is_refused_naming_the_choices() -> None:
    """Any other name: ``ValueError`` listing the four methods."""
    assert METHODS == ("default", "bruteforce", "montecarlo", "sgd")
    with pytest.raises(ValueError) as exc:
        make_localizer(_box(), "Default")
    assert str(exc.value) == "unknown method 'Default'; choose one of default, bruteforce, montecarlo, sgd"
