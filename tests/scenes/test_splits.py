"""Scene splits: seed ranges that never overlap."""

import pytest

from rimbench.errors import RimbenchError
from rimbench.scenes import splits


def test_shipped_splits_are_disjoint_and_train_grows_at_its_end():
    splits.check_disjoint()
    train = splits.split_seeds("train")
    assert train[:200] == list(range(1000, 1200))      # the houses of the shipped demos come first
    assert train[200] == 2000 and len(train) == 800
    assert splits.split_seeds("val-large") == list(range(3000, 3080))
    assert splits.split_seeds("val") == list(range(20))


def test_overlapping_or_malformed_splits_are_refused(monkeypatch):
    monkeypatch.setattr(splits, "_splits", lambda: {"train": {"seeds": [[0, 10], [20, 30]]},
                                                    "val": {"seeds": [25, 27]}})
    with pytest.raises(RimbenchError, match="house seed 25 is in both 'train' and 'val'"):
        splits.check_disjoint()
    monkeypatch.setattr(splits, "_splits", lambda: {"val": {"seeds": ["a", 3]}})
    with pytest.raises(RimbenchError, match="seeds must be"):
        splits.split_seeds("val")
