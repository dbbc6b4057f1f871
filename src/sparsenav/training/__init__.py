"""Training the navigation model (paper section 3): the model (``pipeline``), the steps of its recipe
(``samples``, ``frontends``, ``codes``, ``readout``, ``geometric``), the complex criterion J (``criterion``),
simulated annealing (``annealing``) and the model file (``modelfile``)."""
