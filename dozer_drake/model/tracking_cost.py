"""The NMPC's tracking cost, eq. (15), and its gradient: pure code shared by the OCP
(control.ocp, numpy) and the compiled model (model.compiled), which both see model/ (kept out
of the controller so that the compiled model needs no pydrake, and so that an edit of the
controller does not drop the numba cache)."""


def tracking_cost_and_gradient(theta, theta_sensitivity, reference, inputs, error_weights,
                               input_weight, gradient):
    """J of eq. (15) as control.ocp.Ocp states it, from the predicted theta_1..theta_Np and their
    derivatives d theta_k / d u_j; dJ/du is written into `gradient`. Plain loops, so that the
    compiled backend runs this same code (dozer_drake.model.compiled): numpy's small-array calls
    cost 10 us an evaluation, an eighth of the compiled rollout's own time."""
    horizon, nc = theta_sensitivity.shape
    cost = 0.0
    for j in range(nc):
        gradient[j] = 0.0
    for k in range(horizon):
        weighted_error = error_weights[k] * (reference[k] - theta[k])
        cost += weighted_error * (reference[k] - theta[k])
        for j in range(nc):
            gradient[j] -= 2.0 * weighted_error * theta_sensitivity[k, j]
    for n in range(nc - 1):  # R (u_n - u_{n+1})^2; the held u_{Nc-1} adds no move
        move = inputs[n] - inputs[n + 1]
        cost += input_weight * move * move
        gradient[n] += 2.0 * input_weight * move
        gradient[n + 1] -= 2.0 * input_weight * move
    return cost
