"""experiments layer: analyses of trained learners, one module per question.

* :mod:`pursuit.experiments.tuning`: stage-2 tuning to drifting gratings (paper Fig. 5).
* :mod:`pursuit.experiments.stage2_health`: stage-2 overlap, live nodes, posterior entropy, winner switches.
"""
