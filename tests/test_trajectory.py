import pytest

from aerialvla.kernel.trajectory import EASY_MAX_PATH_M, SpawnArea, choose_description, difficulty, path_length, snap_target, spawn_entry


def test_path_length_sums_3d_steps():
    assert path_length([[0, 0, 0], [3, 4, 0], [3, 4, -12]]) == 17.0
    assert path_length([[1, 2, 3]]) == 0.0
    assert path_length([]) == 0.0


def test_easy_is_full_length_at_most_250():
    assert EASY_MAX_PATH_M == 250.0
    assert difficulty(250.0) == "easy"
    assert difficulty(250.000001) == "hard"
    assert difficulty(10.0, easy_max_m=5.0) == "hard"


def area(key, position, asset="SM_Car"):
    return SpawnArea(key=key, position=position, orientation=(0.0, 0.0, 0.0, 1.0), asset=asset, scale=1.0)


def test_snap_target_measures_to_the_area_key_and_takes_its_object_position():
    a = area((0.0, 0.0, 0.0), (50.0, 50.0, -1.0), "A")
    b = area((10.0, 10.0, 0.0), (11.0, 9.0, -0.5), "B")
    assert snap_target((1.0, 1.0, 0.0), []) == (1.0, 1.0, 0.0)  # no table: mark.json's own position
    assert snap_target((9.0, 9.0, 0.0), [a, b]) == (11.0, 9.0, -0.5)
    # A's object (50, 50, -1) is nearer (2.9 m) than B's (52.2 m), but B's key is nearer (53.7 m vs
    # 67.9 m): the benchmark measures to the key, so B it is
    assert snap_target((48.0, 48.0, 0.0), [a, b]) == (11.0, 9.0, -0.5)
    assert spawn_entry((48.0, 48.0, 0.0), [a, b]).asset == "B"
    assert spawn_entry((1.0, 1.0, 0.0), [a, b]).asset == "A"


def test_description_choice_is_seeded_per_trajectory():
    ds = ["a", "b", "c", "d"]
    picks = [choose_description(ds, 0, f"Map/{i}") for i in range(40)]
    assert picks == [choose_description(ds, 0, f"Map/{i}") for i in range(40)]
    assert set(picks) == {0, 1, 2, 3}
    assert picks != [choose_description(ds, 1, f"Map/{i}") for i in range(40)]
    with pytest.raises(ZeroDivisionError):
        choose_description([], 0, "Map/x")
