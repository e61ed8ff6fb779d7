"""The outputs of the solver, of a transient task's row and of a run's recording at fixed
settings, bit for bit, against the sha256 values stored in tests/data/reference_values.json
(made by the command stored with them).  A change of the code that moves any of them fails
here; if the change is meant to, regenerate the file with that command and say why in the
commit.  `python -m benchmarks.compare OLD NEW CASE` compares two commits on the larger cases.

Bit-identical results also depend on the CPU and the numeric libraries: on a machine other than
the one the values were made on, the comparison is skipped (with the command to regenerate)."""

import json
from pathlib import Path

import pytest

from benchmarks import cases

REF = json.loads((Path(__file__).parent / "data" / "reference_values.json").read_text())


@pytest.fixture(scope="module")
def values():
    if cases.machine() != REF["machine"]:
        pytest.skip(
            f"reference values made on {REF['machine']}, this is {cases.machine()}: regenerate with `{REF['command']}`"
        )
    return cases.reference_values()


@pytest.mark.parametrize("name", sorted(REF["values"]))
def test_output_is_bit_identical_to_the_stored_reference(values, name):
    assert values[name] == REF["values"][name], f"{name} changed; if meant to, regenerate: {REF['command']}"


def test_a_changed_sample_changes_the_digest():
    """The digest sees every sample: one bit of one sample flipped gives another value."""
    import squeal

    name, p, law, o, init = cases.transients(True)[0]
    res = squeal.simulate(p, law, o, initial=init)
    before = cases.transient_digest(res)
    res.y[len(res.y) // 2, 3] = __import__("numpy").nextafter(res.y[len(res.y) // 2, 3], 1.0)
    assert cases.transient_digest(res) != before
