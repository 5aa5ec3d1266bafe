"""The second geometry: the (y, z) cross-section between the sidewalls (issue 31),
docs/cross_section.md.  :class:`~ekt_transient.xsection.problem.CrossSection` is the
steady problem, relaxed by the same ``pseudotime.pseudo_time`` as the column through its
sparse linear algebra; :func:`~ekt_transient.xsection.solve.solve_cross_section` the
driver from a column start."""
