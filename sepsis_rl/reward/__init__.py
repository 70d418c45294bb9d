"""The reward core shared by sepsis and maze: preference labels (eqs. 6-7), the causal preference
transformer (eqs. 8-10), relabelling (eq. 11), IRCR, RRD and reward noise."""
