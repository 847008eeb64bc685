"""Controllers of the workbench.

:mod:`workbench.controllers.two_dof` is the CGT-based 2DOF controller of thesis 3.3 (eq. 3.5-3.11);
:mod:`workbench.controllers.cgt` maps physical parameter estimates to its gains (Property 3.1,
eq. 3.17 and 3.34) and analyses the map's Jacobian (eq. 3.40-3.41).
"""
