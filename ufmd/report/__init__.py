"""`ufmd report`: the study's Table 35.3, figures and warnings from recorded runs."""
