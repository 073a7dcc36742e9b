"""The solvers: gRAC and RAC closed forms, Zhang's initialisation, the centre search, the refinement, its judgment."""
