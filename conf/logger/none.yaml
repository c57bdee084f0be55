# No metrics backend (progress bar and console summary only).
backend: none
