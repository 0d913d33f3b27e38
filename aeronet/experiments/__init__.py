"""The paper's studies, evaluation, traces, figures and the run report."""
