"""`mamba-rl report DIR`: a report of an evaluated sweep, beside the paper's numbers.

Modules: ``paper`` (the paper's Table 1 and appendix numbers, ``paper_numbers.json``), ``sweep_data`` (reading
DIR/sweep_eval.json), ``stats`` (IQM and stratified-bootstrap CIs), ``tables`` (the tables and sentences),
``figures`` (the PNGs), ``document`` (Markdown and HTML rendering), ``build`` (the report), ``command`` (the CLI).
Nothing is imported here, so the command line stays fast.
"""
