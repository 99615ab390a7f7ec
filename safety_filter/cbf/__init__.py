"""The control barrier functions and the filter QP, native (compiled) solvers.

``scaling`` (collision CBF: the scaling SOCP with exact gradient and Hessian), ``inscribed_ellipse``
(the largest ellipse inside the feasible input polytope: an SDP), ``volume_cbf`` (its area as a CBF,
differentiated in the state), ``qp`` / ``qp_exact`` (the filter QP; exact dual active set) and
``stack_kernel`` (rows, SDP, QP and fallbacks of one step in one compiled call).
"""
