# Train on the distribution of test case 3 (REFERENCE.md section 2); validation geometries come from
# the same distribution with seeds disjoint from the fixed test set.
name: case3
