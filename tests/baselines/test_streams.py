"""Tests of `baselines.streams.EpisodeStreams`: one stream per episode, keyed by seed and prior."""

from __future__ import annotations

import numpy as np

from baselines.streams import EpisodeStreams

KEYS = np.random.default_rng(0).normal(size=(4, 6))  # stand-ins for four episodes' prior means


def _started(seed, keys):
    streams = EpisodeStreams(seed, len(keys))
    streams.start(np.ones(len(keys), dtype=bool), keys)
    return streams


def test_an_episode_draws_the_same_numbers_at_any_row_of_any_batch():
    alone = _started(3, KEYS[2:3])
    batch = _started(3, KEYS[[1, 0, 2, 3]])
    np.testing.assert_array_equal(alone.standard_normal(None, (5, 6))[0], batch.standard_normal(None, (5, 6))[2])
    np.testing.assert_array_equal(alone.random(None, (3,))[0], batch.random(None, (3,))[2])


def test_seed_and_episode_both_change_the_stream():
    a = _started(3, KEYS).standard_normal(None, (8,))
    np.testing.assert_array_equal(a, _started(3, KEYS).standard_normal(None, (8,)))
    assert not np.any(a == _started(4, KEYS).standard_normal(None, (8,)))
    assert len({tuple(row) for row in a}) == len(KEYS)  # four episodes, four streams
    nudged = KEYS.copy()
    nudged[1, 0] = np.nextafter(nudged[1, 0], np.inf)  # one ulp: another episode
    b = _started(3, nudged).standard_normal(None, (8,))
    assert not np.any(a[1] == b[1]) and np.array_equal(a[[0, 2, 3]], b[[0, 2, 3]])


def test_restarting_rows_rekeys_only_those_rows():
    streams = _started(1, KEYS)
    first = streams.standard_normal(None, (4,))
    streams.start(np.array([False, True, False, False]), KEYS)  # row 1 starts the same episode again
    again = streams.standard_normal(None, (4,))
    np.testing.assert_array_equal(again[1], first[1])
    assert not np.any(again[[0, 2, 3]] == first[[0, 2, 3]])  # the others continued their streams
    assert streams.standard_normal(np.array([True, False, True, False]), (4,)).shape == (2, 4)


def test_no_seed_draws_fresh_entropy_and_keeps_it():
    a, b = EpisodeStreams(None, 2), EpisodeStreams(None, 2)
    assert a.entropy != b.entropy
    replay = EpisodeStreams(a.entropy, 2)
    np.testing.assert_array_equal(a.standard_normal(None, (3,)), replay.standard_normal(None, (3,)))
