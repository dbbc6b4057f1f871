"""The application layer above ``training`` and ``runtime``: what the command line's jobs run.

- ``protocols``: the real-data protocols — train, run beside ORB-100 and the constant-motion
  floor on the same frames, write a results folder; ``run_loso``, the headline
  leave-one-sequence-out protocol (``sparsenav loso``), and the paper's protocols
  (``sparsenav protocol``);
- ``sweep``: the ν × K1 study of the paper's Table 1 (``sparsenav sweep``), in local
  processes or on a Dask cluster;
- ``flights``: the flight table (``sparsenav flights``): a model flown at other heights and like a
  drone, with and without the height input;
- ``main_job``: the README's first command (``sparsenav demo``): the protocols, the sweep,
  a streaming run and the report.
"""
