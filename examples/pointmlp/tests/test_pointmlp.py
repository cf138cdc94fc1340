from harness.run.testing import check_method


def test_pointmlp_trains_and_scores_every_labelled_point(tmp_path):
    # One epoch on the toy split, simulated under tmp_path; fails unless every labelled
    # validation point was scored.
    found = check_method("pointmlp", tmp_path)
    assert found.scored_points == found.labelled_points > 0
