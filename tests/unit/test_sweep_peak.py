"""sweep.csv's n_peak_at_end: runs whose largest stress is their last increment's (a lower-bound sigma_max)."""
from workflow.sweep import _peak_at_end


def test_a_peak_before_the_end_is_not_counted_and_one_at_the_end_is():
    assert not _peak_at_end({"strain_at_sigma_max": 0.0195, "final_strain": 0.03})
    assert _peak_at_end({"strain_at_sigma_max": 0.03, "final_strain": 0.029999999999999995})
    assert not _peak_at_end({"final_strain": 0.03})                 # a scene without a stress: no claim
