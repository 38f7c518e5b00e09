"""`fusion-poly tune` and `replay --engine ray`: Ray sessions, the search space, trials and their report."""
