"""The benchmark: the paper's Table 1 measured on real characters and motion, for any method."""
