# Plain CSV files in <run dir>/csv
backend: csv
