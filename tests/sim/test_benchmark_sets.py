"""Nothing `make eval` scores is seen by `make train`: the benchmark's two recordings draw disjoint
episodes, the training set holds no map of the unseen-map style and no unseen-object category."""

from aerialvla.sim import simulate as sim
from aerialvla.sim.maps import style_of


def _pairs(episodes: dict[str, int], splits: tuple[str, ...]) -> set[tuple[str, int]]:
    return {(m, i) for m, n in episodes.items() for i in range(n) if sim.split_of(m, i) in splits}


def test_training_and_evaluation_sets_are_disjoint() -> None:
    train = _pairs(sim.TRAIN_EPISODES, ("train",))
    test = _pairs(sim.EVAL_EPISODES, sim.TEST_SPLITS)
    assert len(train) == 144 and len(test) == 60
    assert not train & test
    assert not ({sim.episode_uuid(sim.TRAIN_SEED, m, i) for m, i in train}
                & {sim.episode_uuid(sim.EVAL_SEED, m, i) for m, i in test})
    assert {style_of(m) for m in sim.TRAIN_EPISODES}.isdisjoint({sim.UNSEEN_MAP_STYLE})
    assert {m for m, _ in test if sim.split_of(m, 0) == "test_unseen_map"} == {"ForestPark"}
    for m in sim.TRAIN_EPISODES:
        assert not set(sim.target_categories("train", style_of(m))) & set(sim.UNSEEN_OBJECT_CATEGORIES)
