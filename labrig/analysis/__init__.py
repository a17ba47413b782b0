"""What a run's data says: its figures of merit (``metrics``), the eigensystem realization
algorithm (``era``), and the closed-loop modes of a run beside the design's prediction
(``run_modes``: the paper's Tables 4–5 for every slew)."""
