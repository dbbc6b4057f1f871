"""The decision rules of paper section 3: the OI-ELM (``elm``), the boosted information-extreme classifier
(``infoextreme``), the turn labels (``labels``) and validation folds by sequence (``validation``). Modules are
imported by name: importing the package loads no scikit-learn."""
