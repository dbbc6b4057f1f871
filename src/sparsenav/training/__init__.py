"""Training the navigation model (paper section 3): the model (``model``, stateless at run time), what it
reads and returns (``inputs``), its recipe (``fit``) and the steps of it (``samples``, ``frontends``,
``codes``, ``readout``, ``geometric``), the complex criterion J (``criterion``), simulated annealing
(``annealing``) and the model file (``modelfile``)."""
