"""Black-box perturbations: surrogates, attacks, the perturbation bank and attack schedules."""
