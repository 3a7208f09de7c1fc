"""What cogsym checks of a built controller, above control (which it runs) and below sim (which
reports against it): the envelope of human-torque bounds (:mod:`cogsym.certify.envelope`), the
physical and sampled-data limits above which no controller can be safe
(:mod:`cogsym.certify.physical`) and the robust feasibility of the hard rows
(:mod:`cogsym.certify.feasibility`)."""
