"""In-process fault injection into the numerical core: models, QP solver, learner, measured state.

Every wrapper is switched on and off by ``clock.FaultWindow`` s in *experiment time*, read from
a shared ``clock.FaultClock`` that the in-process harness (``harness.FaultInjectingController``)
advances each control tick. So a fault hits exactly the ticks it is scheduled for, and a run is
reproducible bit for bit. One module per job: the clock and windows (``clock``), faulty models
and learners (``models``), QP faults (``qp``), poisoned states (``state``), the harness
(``harness``), the canned cases (``cases``) and their figures and table (``outcome``).
"""
