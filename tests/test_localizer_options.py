"""``LocalizerOptions.from_mapping`` (core.localizer_options): values as a configuration file
gives them (YAML lists, integers) become the dataclass's own types."""

from __future__ import annotations

from roompose.core.localizer_options import LocalizerOptions


def test_joint_twist_sigma_from_a_list_becomes_a_tuple_of_floats() -> None:
    """A YAML list of integers, in the tracking block or by its flat name."""
    for opts in (LocalizerOptions.from_mapping({"tracking": {"joint_twist_sigma": [1, 3]}}),
                 LocalizerOptions.from_mapping(joint_twist_sigma=[1, 3])):
        sigma = opts.tracking.joint_twist_sigma
        assert sigma == (1.0, 3.0)
        assert type(sigma) is tuple and all(type(v) is float for v in sigma)
    assert LocalizerOptions.from_mapping().tracking.joint_twist_sigma == (2.0, 2.0)
