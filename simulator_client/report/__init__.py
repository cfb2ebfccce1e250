"""Reports: the result tables and the paper's figures of a grid, the report of one run folder."""
