# CSV files: <run_dir>/logs/<exp_name>/scalars/<namespace>/<metric>.csv (step,value rows).
backend: csv
