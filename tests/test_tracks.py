"""Multi-view tracks: union-find over grid cells recovers the true tracks; an injected wrong match is split off;
the bounded selection keeps every window keyframe its share."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.tracks import Tracks, build_tracks, select_tracks

N_PTS = 60


def scene(seed: int = 0, n_img: int = 4, jitter: float = 0.0):
    """Per image, the pixel position of every scene point (points well separated: on a 20 px lattice)."""
    rng = np.random.default_rng(seed)
    base = np.stack(np.meshgrid(np.arange(10), np.arange(6)), -1).reshape(-1, 2)[:N_PTS] * 20.0 + 30.0
    shifts = rng.uniform(-5, 5, (n_img, 1, 2))
    return [base + shifts[i] + 0.37 for i in range(n_img)], rng, jitter


def matches(pos, rng, a, b, idx, jitter):
    """Matches of points ``idx`` between images a and b; a detector-free matcher's keypoints move by ``jitter``."""
    ka = pos[a][idx] + rng.uniform(-jitter, jitter, (len(idx), 2))
    kb = pos[b][idx] + rng.uniform(-jitter, jitter, (len(idx), 2))
    return (a, b, ka, kb)


def as_sets(tr):
    """Each track as the frozenset of (image, rounded position) it contains."""
    out = {}
    for i, u, t in zip(tr.image, tr.uv, tr.track):
        out.setdefault(int(t), set()).add((int(i), tuple(np.round(u).astype(int))))
    return {frozenset(v) for v in out.values()}


def truth(pos, point_ids, imgs):
    return {frozenset((i, tuple(np.round(pos[i][p]).astype(int))) for i in imgs) for p in point_ids}


@pytest.mark.parametrize("jitter", [0.0, 0.4])
def test_chained_pairs_give_the_true_tracks(jitter):
    pos, rng, _ = scene()
    pts = np.arange(N_PTS)
    # Chain 0-1, 1-2, 2-3 plus 0-2: every point is seen in all four images via different pairs.
    pairs = [matches(pos, rng, a, b, pts, jitter) for a, b in [(0, 1), (1, 2), (2, 3), (0, 2)]]
    tr = build_tracks(pairs, cell_px=2.0)
    assert tr.num_tracks == N_PTS and tr.refused == 0
    assert np.all(tr.views() == 4)
    if jitter == 0.0:
        assert as_sets(tr) == truth(pos, pts, range(4))
    else:  # positions are cell means: within the jitter of the truth
        for t in range(tr.num_tracks):
            sel = tr.track == t
            imgs = tr.image[sel]
            assert sorted(imgs) == [0, 1, 2, 3]
            errs = [np.min(np.linalg.norm(pos[i] - u, axis=1)) for i, u in zip(imgs, tr.uv[sel])]
            assert max(errs) < 0.4 * np.sqrt(2)  # a mean of keypoints each within the jitter


def test_partial_tracks_and_min_views():
    pos, rng, _ = scene(1)
    pairs = [matches(pos, rng, 0, 1, np.arange(0, 40), 0.0), matches(pos, rng, 1, 2, np.arange(20, 60), 0.0)]
    tr = build_tracks(pairs, cell_px=2.0)
    assert tr.num_tracks == N_PTS
    v = tr.views()
    assert np.sum(v == 3) == 20 and np.sum(v == 2) == 40
    assert build_tracks(pairs, cell_px=2.0, min_views=3).num_tracks == 20
    assert as_sets(build_tracks(pairs, cell_px=2.0, min_views=3)) == truth(pos, range(20, 40), range(3))


def test_injected_wrong_match_is_split_off_and_every_true_track_kept():
    pos, rng, _ = scene(2)
    pts = np.arange(N_PTS)
    pairs = [matches(pos, rng, a, b, pts, 0.0) for a, b in [(0, 1), (1, 2)]]
    # Wrong match: point 5 in image 0 to point 17 in image 2: it would join the tracks of points 5 and 17, which would
    # then have two observations in every image.
    pairs.append((0, 2, pos[0][[5]], pos[2][[17]]))
    tr = build_tracks(pairs, cell_px=2.0)
    assert tr.refused == 1
    assert as_sets(tr) == truth(pos, pts, range(3))


def test_wrong_matches_inside_a_pair_are_refused_where_they_conflict():
    pos, rng, _ = scene(4)
    pts = np.arange(N_PTS)
    pairs = [matches(pos, rng, a, b, pts, 0.0) for a, b in [(0, 1), (1, 2), (0, 2)]]
    # In the last pair, 10 matches point to the wrong point (a cyclic shift): each contradicts the chain 0-1-2.
    a, b, ka, kb = pairs[2]
    kb = kb.copy()
    kb[:10] = np.roll(kb[:10], 1, axis=0)
    pairs[2] = (a, b, ka, kb)
    tr = build_tracks(pairs, cell_px=2.0)
    assert tr.refused == 10
    assert as_sets(tr) == truth(pos, pts, range(3))


def test_wrong_match_to_an_unmatched_point_stays_a_short_track():
    pos, rng, _ = scene(3)
    pairs = [matches(pos, rng, 0, 1, np.arange(30), 0.0)]
    pairs.append((1, 2, pos[1][[3]], pos[2][[40]] + 7.0))  # a wrong, but self-consistent, extension
    tr = build_tracks(pairs, cell_px=2.0)
    assert tr.num_tracks == 30 and tr.refused == 0
    assert int(np.max(tr.views())) == 3  # only geometry (BA's robust kernel) can reject this one


def test_neighbouring_cells_of_one_image_merge_and_far_ones_do_not():
    a = np.array([[10.0, 10.0]])
    pairs = [(0, 1, a, np.array([[50.9, 20.0]])), (0, 1, a + 0.1, np.array([[51.1, 20.0]]))]  # cells 25 and 25.5
    tr = build_tracks(pairs, cell_px=2.0)
    assert tr.num_tracks == 1 and tr.refused == 0
    np.testing.assert_allclose(tr.uv[tr.image == 1][0], [51.0, 20.0])
    far = [(0, 1, a, np.array([[50.0, 20.0]])), (0, 1, a, np.array([[60.0, 20.0]]))]
    tr = build_tracks(far, cell_px=2.0)  # the second contradicts the first: refused
    assert tr.num_tracks == 1 and tr.refused == 1
    np.testing.assert_allclose(tr.uv[tr.image == 1][0], [50.0, 20.0])


def test_empty_and_bad_input():
    assert build_tracks([]).num_tracks == 0
    assert build_tracks([(0, 1, np.zeros((0, 2)), np.zeros((0, 2)))]).num_tracks == 0
    with pytest.raises(ValueError, match="pair"):
        build_tracks([(0, 1, np.zeros((3, 2)), np.zeros((2, 2)))])


def wide_window():
    """Keyframes 0-5: 60 points tracked through images 0-4 (5 views each), and 40 others seen only by images 4
    and 5 (2 views): the newest keyframe's tracks are all short, as after a turn."""
    img, trk = [], []
    for t in range(60):
        img += [0, 1, 2, 3, 4]
        trk += [t] * 5
    for t in range(60, 100):
        img += [4, 5]
        trk += [t, t]
    img, trk = np.array(img, np.int64), np.array(trk, np.int64)
    return Tracks(img, np.zeros((len(img), 2)), trk, 100)


def test_select_tracks_longest_first_starves_the_newest_keyframe_without_quota():
    tr = wide_window()
    keep = select_tracks(tr, 50, list(range(6)), quota=0)
    assert len(keep) == 50 and (tr.views()[keep] == 5).all()
    assert not np.isin(tr.track[tr.image == 5], keep).any()


def test_select_tracks_tops_up_each_window_keyframe_to_its_quota():
    tr = wide_window()
    keep = select_tracks(tr, 50, list(range(6)), quota=25)
    assert len(set(keep.tolist())) == len(keep) == 75  # 50 longest, then 25 of keyframe 5's own
    assert (tr.views()[keep[:50]] == 5).all()
    assert np.isin(tr.track[tr.image == 5], keep).sum() == 25
    # a keyframe the longest tracks already cover gets nothing more; a quota above its tracks takes them all
    assert len(select_tracks(tr, 50, [0, 1], quota=25)) == 50
    assert np.isin(tr.track[tr.image == 5], select_tracks(tr, 50, [5], quota=1000)).sum() == 40


def test_select_tracks_keeps_everything_under_the_bound():
    tr = wide_window()
    assert sorted(select_tracks(tr, 500, [5], quota=10).tolist()) == list(range(100))
