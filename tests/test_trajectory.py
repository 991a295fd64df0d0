import pytest

from aerialvla.trajectory import EASY_MAX_PATH_M, choose_description, difficulty, path_length, snap_target


def test_path_length_sums_3d_steps():
    assert path_length([[0, 0, 0], [3, 4, 0], [3, 4, -12]]) == 17.0
    assert path_length([[1, 2, 3]]) == 0.0
    assert path_length([]) == 0.0


def test_easy_is_full_length_at_most_250():
    assert EASY_MAX_PATH_M == 250.0
    assert difficulty(250.0) == "easy"
    assert difficulty(250.000001) == "hard"
    assert difficulty(10.0, easy_max_m=5.0) == "hard"


def test_snap_target_takes_the_nearest_spawn_point_or_keeps_the_mark():
    assert snap_target((1.0, 1.0, 0.0), []) == (1.0, 1.0, 0.0)
    assert snap_target((1.0, 1.0, 0.0), [[10.0, 0.0, 0.0], [2.0, 2.0, -1.0]]) == (2.0, 2.0, -1.0)


def test_description_choice_is_seeded_per_trajectory():
    ds = ["a", "b", "c", "d"]
    picks = [choose_description(ds, 0, f"Map/{i}") for i in range(40)]
    assert picks == [choose_description(ds, 0, f"Map/{i}") for i in range(40)]
    assert set(picks) == {0, 1, 2, 3}
    assert picks != [choose_description(ds, 1, f"Map/{i}") for i in range(40)]
    with pytest.raises(ZeroDivisionError):
        choose_description([], 0, "Map/x")
