"""tests/mutants.toml stays applicable: every snippet is found exactly once, every test file exists.

A failure here means code a mutant targets has changed: update or drop that mutant
(``python tests/mutate.py --only NAME`` then checks that it is still killed).
"""

import mutate


def test_every_mutant_applies_exactly_once():
    mutants = mutate.load()
    assert len(mutants) >= 40
    assert {m.package for m in mutants} == set(mutate.PACKAGES)
    assert not [m.name for m in mutants if m.file.startswith("atvsnet/data/")]
