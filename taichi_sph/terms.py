"""Pair terms, each written once and shared by every solver.

Notation: particle i, neighbour j, r_ij = x_i - x_j, v_ij = v_i - v_j, W the smoothing
kernel, grad_w = grad_i W(r_ij) (computed once per pair by the caller, shared by the
terms of one neighbour walk), h_s the smoothing length (half the support radius:
Monaghan's h).
Equations from Koschier, Bender, Solenthaler & Teschner 2019, "Smoothed Particle
Hydrodynamics Techniques for the Physics Based Simulation of Fluids and Solids" (K19).
"""

import taichi as ti


@ti.func
def density_term(W, m_j, r_ij):
    """rho_i = sum_j m_j W_ij  (K19 eq. 9)."""
    return m_j * W.value(r_ij.norm())


@ti.func
def pressure_term(m_j, pi_rho2, pj_rho2, grad_w):
    """a_i = -sum_j m_j (p_i/rho_i^2 + p_j/rho_j^2) grad W_ij  (K19 eq. 26, symmetric form)."""
    return -m_j * (pi_rho2 + pj_rho2) * grad_w


@ti.func
def laminar_viscosity_term(dim: ti.template(), nu, vol_j, v_ij, r_ij, h_s, grad_w):
    """a_i = 2 (d + 2) nu sum_j V_j (v_ij . r_ij) / (|r_ij|^2 + 0.01 h^2) grad W_ij
    (Morris et al. 1997; K19 eq. 40)."""
    return (2.0 * (dim + 2) * nu * vol_j * v_ij.dot(r_ij) / (r_ij.norm_sqr() + 0.01 * h_s * h_s)) * grad_w


@ti.func
def artificial_viscosity_term(alpha, c, m_j, rho_i, rho_j, v_ij, r_ij, h_s, grad_w):
    """a_i = -sum_j m_j Pi_ij grad W_ij, Pi_ij = -nu (v_ij.r_ij)/(|r_ij|^2 + 0.01 h^2) for
    approaching pairs, nu = 2 alpha h c / (rho_i + rho_j)  (Monaghan 1992; Becker & Teschner
    2007, eq. 11)."""
    a = ti.Vector.zero(float, r_ij.n)
    vr = v_ij.dot(r_ij)
    if vr < 0:
        nu = 2.0 * alpha * h_s * c / (rho_i + rho_j)
        a = (m_j * nu * vr / (r_ij.norm_sqr() + 0.01 * h_s * h_s)) * grad_w
    return a


@ti.func
def continuity_term(m_j, v_ij, grad_w):
    """d rho_i / dt = sum_j m_j v_ij . grad W_ij: the continuity equation (Monaghan 1992)."""
    return m_j * v_ij.dot(grad_w)


@ti.func
def density_diffusion_term(delta_h_c, vol_j, rho_ij, rho_hydro_ji, r_ij, h_s, grad_w):
    """d rho_i / dt += delta h c0 sum_j psi_ij . grad W_ij V_j, psi_ij = 2 (rho_ji - rho_ji^H) r_ji / |r_ij|^2
    (delta-SPH: Molteni & Colagrossi 2009; Antuono et al. 2010), with rho_ji =
    rho_j - rho_i (here -rho_ij) and rho_ji^H its hydrostatic part (Fourtakas et al. 2019),
    so that still water diffuses nothing."""
    psi = -2.0 * (-rho_ij - rho_hydro_ji) / (r_ij.norm_sqr() + 0.01 * h_s * h_s)
    return delta_h_c * vol_j * psi * r_ij.dot(grad_w)
