"""The networks: the PFNN and its phase function, the baselines (MLP, MANN), dropout,
and the native Adam step."""
