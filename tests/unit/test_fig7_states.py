"""The paper's three states of Fig. 7 (workflow/timeseries.py propagation_index, used by the ParaView
series and by fig7_von_mises.png): the propagation state lies strictly between the first tear and
sigma_max, halfway in strain; none when nothing lies between."""
from workflow.timeseries import propagation_index


def test_the_propagation_state_is_halfway_between_the_first_tear_and_sigma_max():
    strains = [0.010, 0.011, 0.012, 0.013, 0.014, 0.015]      # from the first tear on
    assert propagation_index(strains, 0.014) == 2               # halfway: 0.012
    assert propagation_index(strains, 0.015) in (2, 3)          # 0.0125: either neighbour
    assert propagation_index(strains, 0.013) in (1, 2)


def test_no_propagation_state_when_nothing_lies_between():
    strains = [0.010, 0.011, 0.012]
    assert propagation_index(strains, 0.011) is None           # sigma_max one increment after the first tear
    assert propagation_index(strains, 0.010) is None           # at the first tear
    assert propagation_index(strains, 0.008) is None           # before it
