"""Limb refinement: MarsNet's coarse circle refined in the graph by a gradient-weighted horizon fit.

A regression from a pooled image cannot place the limb to a fraction of a pooled pixel; the image itself can. This
stage takes the backbone's coarse CAD circle and its sigmas and returns a refined circle whose covariance comes from
the fit. It is fixed arithmetic plus a few constants fitted after training (no trained weights), exported to ONNX
with the backbone (Conv, Gather, GatherElements, MatMul and elementwise operators; no TopK, Inverse or loops), and
runs in onnxruntime and OpenCV DNN alike.

**Edge evidence.** The normalised image, average-pooled by ``pool`` (pooled pixel (i, j) has its centre at full
resolution x = pool i + (pool - 1) / 2), is differentiated by fixed Sobel kernels at the picked pixels only (one gather
of their 3 x 3 neighbourhoods; no gradient at the frame's border). The fit does not visit every pixel: ``RAYS`` rays
from the coarse limb's centre, each sampled at one-pooled-pixel steps across +-(2 b_0) of the coarse limb, pick the
pooled pixels nearest those points (4,352 samples of the 65,536 pooled pixels: onnxruntime's cost here is per
operator and per element, so the annulus is what makes the refinement affordable). The pixels' own coordinates
enter the fit, so the rounding costs no accuracy, and the rays start from the limb centre and radius rounded to whole
pooled pixels, so the picked set does not flicker with the last digits in which two engines' coarse circles differ.
(The model pools the raw DN and takes the normalisation's scale on the gradient, whose kernels sum to zero, so the
black level drops out: :meth:`LimbRefiner.sample`.) With the current circle's limb centre
``c_e`` and radius ``r_e`` (below), each picked pixel ``p`` gets the weight

    v(p) = relu(-g(p) . (p - c_e) - K sigma_g r_e) * exp(-d(p)^2 / (2 b_k^2)),
    d(p) = (|p - c_e|^2 - r_e^2) / (2 r_e),      w(p) = v(p)^2 / max_p v(p)

the inward radial component of the gradient ``g`` above ``K = 3`` times its noise ``sigma_g`` (the Sobel derivative's
standard deviation, 0.433 times the pooled image's pixel noise: the smallest standard deviation over its 16 x 16-pixel
blocks, at least 1 raw DN; :meth:`LimbRefiner.noise_level`), so a noise-only annulus gives no weight (the lit limb's
brightness rises towards the disk; the terminator of a crescent and the far side of a cosmic ray point outwards and get
no weight), times ``|p - c_e|`` (which varies by a few percent across the band: a harmless area element), times a
Gaussian gate of width ``b_k`` around the current limb (``d`` is the distance to the limb circle to first order in ``d /
r_e``), squared so that bright stretches of limb count more than faint ones (the fit is invariant to the weights' scale,
so dividing by the largest only keeps float32 in range; the absolute evidence enters the covariance below): near the
cusps Basilisk's zeroing of faint values (everything at or below 6 g DN) eats the outer half of a dim edge and pulls it
inwards (squaring lowered the held-out error at phases up to 150 deg in a design trial of an earlier session).

**The fit** (Christian and Robinson 2016, "Noniterative Horizon-Based Optical Navigation by Cholesky
Factorization", JGCD 39(12); Christian 2021, IEEE Access 9). A sphere's limb seen through a pinhole is the cone of
lines of sight ``s`` (unit vectors) with ``s . n = 1``, ``n = r_hat / cos(rho)``: Mars' centre direction ``r_hat``
and angular radius ``rho``. With ``q = (x', y', 1)`` the normalised image coordinates (``x' = (x - c_x) / f_x``) and
``h = |q|``, the condition is linear in ``n``: ``n . q = h``. Each iteration solves for the correction ``dn`` of the
current ``n_0`` by weighted least squares on the residuals ``e = h - n_0 . q``, in coordinates centred and scaled
on the current limb (``xi = (x' - a_x) / tan(rho_0)``, likewise ``eta``): a 2 x 2 system by Cramer's rule on the
weighted central moments, then the intercept from the means, all in float32 without cancellation: the moments are
taken about the weighted means (two passes), not about the circle's centre (raw moments of the image coordinates
lost three to four digits, a first version with them differed by 6e-3 px between engines; moments about the
centre still lost two to three on a short arc far from it, 1.5e-3 px on a thin crescent, against 1e-4 px now).
The CAD circle follows exactly, perspective included (the projection of Mars' centre is not the centre of its limb
ellipse: up to 3 px apart in the paper's camera 2 deg off-axis):

    center = (c_x + f_x n_x / n_z, c_y + f_y n_y / n_z),      radius_px = f_x tan(rho) = f_x sqrt(|n|^2 - 1)

the labels' definition (``renderer/labels.py``: ``f tan(asin(R / |r|))``). Each iteration's step is clipped to
+-2 b_k per output, so a frame without a limb cannot throw the circle away (or to infinity).

**The gate follows the limb, not the CAD circle**: for a centre direction at ``theta`` off-axis the limb ellipse
spans ``f tan(theta +- rho)`` along the radial line, so its centre is ``a (1 + tan^2 rho) / (1 - |a|^2 tan^2 rho)``
(``a`` the CAD centre in normalised coordinates, ``|a| = tan theta``) and its radial semi-axis
``tan rho (1 + |a|^2) / (1 - |a|^2 tan^2 rho)``; the tangential semi-axis differs by a factor ``~ 1 + theta^2 / 2``
(< 0.2 % here), far inside any gate.

**Band schedule** ``b_k`` = (8, 4, 2.5) px, three unrolled iterations. The first gate must hold the coarse error's tail
(the shipped backbone's coarse circle is several px off on held-out Table 6 frames, more on thin crescents: README,
MarsNet): at ``b_0 = 8`` px an edge 12 px away keeps ``exp(-1.1)`` of its weight, inside the sampled annulus of +-16 px.
The last stays at the blurred edge's own width (Basilisk's box blur up to 5 px plus the Sobel and pooling support),
since a gate narrower than the edge profile pulls the estimate towards the previous iterate instead of the profile's
centre. The schedule, the third iteration, the pooling (2 rather than 4 or none) and the number of rays (256 rather
than 128, 192 or 384) were chosen by comparisons in earlier sessions, partly on the old held-out set (README,
MarsNet: the fresh held-out set ``out/heldout-t6b`` was rendered after those choices). Thin crescents (phase above
150 deg) are what is left: a short, faint arc leaves the radius and the centre along its axis loosely determined.

**Graph cost.** onnxruntime's cost here is about a microsecond per operator on a few numbers, and 3.5-9 us per operator
on the ``K`` = 4,352 picked pixels (an elementwise product, an exp, a concatenation; measured on the 2-core machine), so
the graph is written for few operators, and above all few of the K-sized ones: everything that does not depend on an
iteration's circle (each picked pixel's offset ``(u, v)`` from the rays' origin and ``u^2 + v^2``, the gradient and
``-g . (u, v)``, the normalised coordinates and ``h - 1``) is computed once, as three stacks of four planes
(:class:`Annulus`), so an iteration's gate distance and inward gradient are each one ``(B, 1, 4)`` row times a stack
(:meth:`LimbRefiner.weights`), and its design ``(xi, eta)`` and residual one ``(B, 3, 4)`` matrix times another
(:meth:`LimbRefiner.fit`), with no add, slice or concatenation over the pixels after the product; the weights stay
``(B, 1, K)`` and the means and moments are divided by the weights' sum after their products, not the weights before.
The circle's terms are computed once per iteration (:meth:`LimbRefiner.geometry`); diagonals, diagonal matrices and
the 3 x 3 adjugate are single strided slices, products and one gather (:func:`diag3`, :func:`inverse3`). The same
arithmetic in other operators: the shipped model's outputs agree with the previous graph's within 9.2e-5 px (mean; the
worst frame a crescent at 159 deg of phase, sigmas 1.4-5.1 px; 20 of 600 frames beyond 3e-5 px) and 3.9e-5 (log-
variance) on all 600 frames of out/heldout-t6b (float32 rounding in another order; a one-off comparison), for about 2 %
fewer instructions per frame (callgrind over 16 frames, the session's creation taken as equal).

**A learned bias correction** (:func:`bias_features`, 9 x 3 coefficients fitted by least squares on training
frames, ``marsopnav.model.calibration.fit_bias_correction``): the fit's systematic error depends on which part of
the limb is lit, which the arc's weighted centroid tells. The oblate limb against the spherical CAD label moves the
fitted centre towards the Sun by up to ``a - b`` (0.5-0.8 px here) and shrinks the radius as much; faint cusps and
crescents thinner than the blur move the edge with the arc's length. (Its effect on held-out frames was measured in an
earlier session; the current errors are in the README, MarsNet.)

**Covariance.** With the weights' sum ``S``, ``N_eff = S^2 / sum w^2`` (the effective number of pixels; times ``min(1, 2
pi r / (pool RAYS))`` with ``r`` the CAD radius (within 0.2 % of ``r_e`` here), since on a limb shorter than ``RAYS``
pooled pixels neighbouring rays pick the same pixel, which would count its evidence twice and shrink a small disk's
sigmas two- to three-fold) and the fit's weighted residual variance ``sigma_e^2``, the correction ``u`` has the
covariance ``sigma_e^2 / N_eff`` times the inverse of the weighted normal matrix over ``S``, plus an isotropic ``(E_0 /
E)^24`` px^2 with the absolute edge evidence ``E``, the number of rays whose inward gradient above the noise adds up to
a visible edge (:data:`EVIDENCE_RAYS` ``E_0 = 20``, :data:`RAY_CONTRAST`): a noise-only frame, or an in-shadow frame
whose annulus holds only hot pixels or a cosmic ray, gets a variance far above the coarse one, written in the centred
form (positive semi-definite by construction, no 3 x 3 inversion) and carried to pixels by the Jacobian of the map to
the CAD circle (its diagonal: the terms of the order of the off-axis angle change the sigmas by a few percent). The
fit's covariance is then ``k`` times that plus a floor ``f^2`` per output (an error common to the arc, what the bias
correction leaves), each variance capped at ``MAX_FIT_VARIANCE_PX2``. It is combined with the coarse circle as two
Gaussian measurements (gain ``G = D (D + S)^-1``, covariance in Joseph's form ``(I - G) D (I - G)^T + G S' G^T`` with
``S'`` the fit's covariance under the outputs' calibration below, 3 x 3 inverses by the adjugate after a Jacobi scaling:
ONNX has no Inverse op): a well-lit limb dominates, and a frame without evidence (``N_eff`` -> 0: an empty frame, a limb
outside the annulus) returns the coarse circle and its sigmas, never a NaN. ``k`` and ``f`` are chosen on the validation
split for the combined circle's accuracy, then each output's sigma gets its own calibration there: a variance floor, a
term ``c v_arc^p`` in the fit's arc variance (an edge error common to the arc, amplified by a short arc; ``p`` 1 or 2,
since the thin crescents' errors grow faster than linearly with it) and a scale, all on the fit's part (``S' = s^2 (S +
f_out + c v_arc^p)``, so a fit that carries nothing leaves the coarse sigma untouched), fitted to the 1- and 2-sigma
coverages (``marsopnav.model.calibration.fit_refinement_error_model``). So the sigmas follow each image's arc (the
normal matrix), edge width and noise (the residual)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

#: Rays and radial samples per ray of the annulus the fit reads.
RAYS = 256
RAY_SAMPLES = 17
#: Regularisers of the sums of weights (a lit limb sums to 1e3-1e5 in these units): an empty frame stays finite
#: and carries no information.
EPS_WEIGHT = 1e-3
EPS_DET = 1e-12
#: Ridge of the fit's 2 x 2 step, in squared radii (a full limb's moments are 0.5, an even half limb's 0.1 and 0.5).
RIDGE = 1e-3
#: Smallest residual standard deviation of the fit, px (a noise-free synthetic edge would otherwise claim infinite
#: precision).
RESID_FLOOR_PX = 0.01
#: The largest variance a fit can claim, px^2 (a frame with no limb: the coarse circle then stands alone; at 1e8
#: against a coarse variance of ~500 px^2 the gain is 5e-6 and the coarse sigma comes back to 1e-5 relative).
MAX_FIT_VARIANCE_PX2 = 1e8
#: Absolute edge evidence (module docstring, "Edge evidence"): an inward gradient counts only above this many
#: standard deviations of its noise; 0.433 is the standard deviation of the Sobel derivative (kernel / 8: sum of
#: squared weights 12 / 64) of white noise of unit standard deviation.
NOISE_SIGMAS = 3.0
SOBEL_NOISE_GAIN = math.sqrt(12.0) / 8.0
#: The smallest pixel noise assumed, in raw DN (an 8-bit frame's step: a sky zeroed to the black level, as Basilisk
#: does, has no measurable noise but its quantisation still hides edges below a DN).
NOISE_FLOOR_DN = 1.0
#: Edge evidence ``E`` (module docstring, "Covariance"): the rays that see an edge, each ray's inward gradient above
#: the noise summed along it (over r_e: the edge's contrast, normalised units) and counted up to 1 at
#: ``RAY_CONTRAST`` (4.8 DN of 240), times the rays' duplication factor. The fit's covariance gets an isotropic
#: ``(EVIDENCE_RAYS / E)^EVIDENCE_POWER NO_EVIDENCE_VARIANCE_PX2`` added, a nearly hard gate at 20 rays (28 deg of a
#: limb of 81 px or more): on
#: the held-out Table 6 frames lit limbs give 23 or more rays (1st percentile; median 104), the 37 in-shadow frames
#: (hot pixels and cosmic rays in the annulus) at most 9 (2e8 px^2); two hot pixels on the limb of a 40 px disk give
#: 11 (2e6 px^2: a fit through two points claims ~0.07 px^2, which must end far above a coarse variance of ~25-500).
RAY_CONTRAST = 0.02
#: The isotropic variance (px^2) added to the fit's covariance at ``E = E_0`` (times ``(E_0 / E)^24``: 0.01 px^2 at
#: 24 rays, 2e6 px^2 for two hot pixels on a 40 px limb, 1e8 px^2, the cap, with no evidence).
NO_EVIDENCE_VARIANCE_PX2 = 1.0
EVIDENCE_RAYS = 20.0
EVIDENCE_POWER = 24
#: The largest tan(off-axis angle) tan(angular radius) of a coarse circle the refinement takes (see
#: :meth:`LimbRefiner.plausible`; 0.7: a disk 35 deg off-axis with a 45 deg angular radius, far beyond these frames).
MAX_TAN_PRODUCT = 0.7


class Geometry(NamedTuple):
    """A CAD circle's terms (:meth:`LimbRefiner.geometry`), each ``(B, 2)`` or ``(B, 1)``: the normalised centre
    ``a`` and ``t = tan(rho)``, the limb ellipse's centre (px) and radial semi-axis ``r_e`` (px), the cone's ``n_xy``
    and ``n_z - 1``."""

    a: torch.Tensor
    t: torch.Tensor
    limb_centre: torch.Tensor
    limb_radius: torch.Tensor
    n_xy: torch.Tensor
    mz: torch.Tensor


class Annulus(NamedTuple):
    """The picked pixels of :meth:`LimbRefiner.sample`, planes over the ``K`` pixels: ``xy`` ``(B, 2, K)`` px, and
    three stacks of four planes, each a pair of coordinates, ones and one more plane, so that an iteration's terms
    are each one product of a row of four coefficients with a stack (no separate add, no slicing of a product):
    ``uvu`` ``(B, 4, K)`` the offset ``(u, v)`` from the rays' origin ``origin`` ``(B, 2)`` px, ones and ``u^2 +
    v^2``; ``ggu`` ``(B, 4, K)`` the Sobel gradient ``g`` (zero outside the frame), ones and ``-g . (u, v)``;
    ``xynh`` ``(B, 4, K)`` the normalised coordinates ``(x', y')``, ones and ``h - 1 = |q| - 1``; and ``inside``
    ``(B, K)`` 1 where the sample fell inside the frame; ``one`` ``(B, 1)`` ones (the coefficient of a stack's
    fourth plane, made once rather than per iteration: under a dynamic batch each costs a Shape and an Expand, and
    padding a row costs more). The single planes are properties (``uv1``, ``uu``,
    ``g``, ``gu``, ``xyn``, ``hm1``)."""

    xy: torch.Tensor
    uvu: torch.Tensor
    ggu: torch.Tensor
    xynh: torch.Tensor
    origin: torch.Tensor
    inside: torch.Tensor
    one: torch.Tensor

    @property
    def uv1(self) -> torch.Tensor:
        return self.uvu[:, :3]

    @property
    def uu(self) -> torch.Tensor:
        return self.uvu[:, 3]

    @property
    def g(self) -> torch.Tensor:
        return self.ggu[:, :2]

    @property
    def gu(self) -> torch.Tensor:
        return -self.ggu[:, 3]

    @property
    def xyn(self) -> torch.Tensor:
        return self.xynh[:, :2]

    @property
    def hm1(self) -> torch.Tensor:
        return self.xynh[:, 3]


class LimbRefiner(nn.Module):
    """The 2 x 2-pooled raw DN image ``(B, 1, H / p, W / p)`` (or a normalised one) and the coarse circle -> refined
    circle and covariance (see the module docstring).

    ``intrinsics_px``: (f_x, f_y, c_x, c_y) of the camera the model is for; ``bands_px``: the gate width of each
    unrolled iteration (full-resolution px); ``pool``: the average pooling before the gradient; ``noise_floor``:
    the smallest pixel noise of the pooled normalised image (:meth:`noise_level`).
    """

    def __init__(self, input_shape_px, intrinsics_px, bands_px, pool: int = 2, noise_floor: float = 0.0):
        super().__init__()
        h, w = (int(v) for v in input_shape_px)
        self.input_shape_px = (h, w)
        self.pool = p = int(pool)
        self.bands_px = tuple(float(b) for b in bands_px)
        fx, fy, cx, cy = (float(v) for v in intrinsics_px)
        # Annulus half-width: twice the first gate (the coarse error's tail), in whole pooled pixels.
        half = max(1, int(math.ceil(2.0 * self.bands_px[0] / p)))
        self.ray_half_width_px = half * p
        self.n_samples = 2 * half + 1
        self.valid_shape = (h // p - 2, w // p - 2)
        buf = {"persistent": False}
        self.register_buffer("intrinsics", torch.tensor([fx, fy, cx, cy], dtype=torch.float32), **buf)
        self.register_buffer("noise_floor", torch.tensor(float(noise_floor)), **buf)
        sobel = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]]) / 8.0
        phi = torch.arange(RAYS, dtype=torch.float64) * (2 * math.pi / RAYS)
        dirs = torch.stack([torch.cos(phi), torch.sin(phi)])[None, :, :, None]  # (1, 2, M, 1)
        self.register_buffer("ray_dirs", dirs.float(), **buf)
        self.register_buffer("ray_offsets", (torch.arange(-half, half + 1, dtype=torch.float32) * p)[None, None], **buf)
        # The 3 x 3 neighbourhood of a pooled pixel as offsets of its flat index, and the Sobel weights on it.
        wp = w // p
        offsets = [dr * wp + dc for dr in (-1, 0, 1) for dc in (-1, 0, 1)]
        self.register_buffer("patch_offsets", torch.tensor(offsets), **buf)
        self.register_buffer("sobel", torch.stack([sobel.reshape(-1), sobel.T.reshape(-1)]), **buf)  # (2, 9)
        self.register_buffer("eye2", torch.eye(2), **buf)
        #: The fit's error model (calibrated on the validation split): a factor on the residual variance per
        #: effective pixel, and the variance (px^2) of an edge error common to the whole arc.
        self.register_buffer("fit_noise_scale", torch.tensor(1.0), **buf)
        self.register_buffer("fit_floor_px2", torch.zeros(3), **buf)
        #: The learned correction of the fit's systematic error: ``(BIAS_FEATURES, 3)`` px.
        self.register_buffer("bias_coefficients", torch.zeros(BIAS_FEATURES, 3), **buf)

    # -- geometry ------------------------------------------------------------------------------------------------

    def plausible(self, circle: torch.Tensor) -> torch.Tensor:
        """The coarse circle ``(B, 3)`` px clamped to where the fit's geometry holds: the centre within half a frame
        outside the image, the radius at least ``2 pool`` px, at most one frame size, and small enough that all of
        Mars lies in front of the camera (``tan(theta) tan(rho) <= MAX_TAN_PRODUCT``; at 1 the limb ellipse becomes
        a parabola and its centre, :meth:`geometry`'s ``limb_centre``, goes to infinity). A garbage backbone output
        (a blank or saturated frame) so cannot carry the refinement to a NaN."""
        h, w = self.input_shape_px
        lo = torch.tensor([-0.5 * w, -0.5 * h], dtype=circle.dtype, device=circle.device)
        centre = torch.minimum(torch.maximum(circle[:, :2], lo), lo + 2.0 * torch.tensor([w, h]).to(lo))
        a = (centre - self.intrinsics[2:]) / self.intrinsics[:2]
        r_max = MAX_TAN_PRODUCT * self.intrinsics[0] / torch.sqrt((a * a).sum(1, keepdim=True) + 1e-12)
        radius = torch.minimum(torch.clamp(circle[:, 2:], 2.0 * self.pool, float(max(h, w))), r_max)
        return torch.cat([centre, radius], 1)

    def normalised(self, circle: torch.Tensor):
        """CAD circle ``(B, 3)`` -> the normalised centre ``a = (a_x, a_y)`` ``(B, 2)`` and ``t = tan(rho)``
        ``(B, 1)``."""
        return (circle[:, :2] - self.intrinsics[2:]) / self.intrinsics[:2], circle[:, 2:] / self.intrinsics[0]

    def geometry(self, circle: torch.Tensor) -> Geometry:
        """CAD circle ``(B, 3)`` -> its :class:`Geometry`: the normalised centre and ``tan(rho)``, the limb ellipse's
        centre and radial semi-axis (module docstring), and the cone ``n`` (:meth:`cone`), from one set of shared
        terms (each iteration needs them all)."""
        a, t = self.normalised(circle)
        a2 = (a * a).sum(1, keepdim=True)
        t2 = t * t
        inv_den = 1.0 / (1.0 - a2 * t2)
        one_t2, one_a2 = 1.0 + t2, 1.0 + a2
        centre = self.intrinsics[2:] + self.intrinsics[:2] * a * (one_t2 * inv_den)
        k = torch.sqrt(one_t2 / one_a2)
        # k - 1 = (t^2 - |a|^2) / ((1 + |a|^2)(1 + k)), without the cancellation of k - 1 in float32.
        mz = (t2 - a2) / (one_a2 * (1.0 + k))
        return Geometry(a, t, centre, self.intrinsics[0] * t * one_a2 * inv_den, k * a, mz)

    def circle_from_cone(self, n_xy: torch.Tensor, mz: torch.Tensor):
        """(n_x, n_y) ``(B, 2)`` and ``n_z - 1`` ``(B, 1)`` -> CAD circle ``(B, 3)`` and ``tan^2 rho`` ``(B, 1)``."""
        nz = torch.clamp(1.0 + mz, min=0.5)
        tan2 = torch.clamp((n_xy * n_xy).sum(1, keepdim=True) + mz * (2.0 + mz), min=1e-8)
        centre = self.intrinsics[2:] + self.intrinsics[:2] * n_xy / nz
        return torch.cat([centre, self.intrinsics[0] * torch.sqrt(tan2)], 1), tan2

    # -- evidence -------------------------------------------------------------------------------------------------

    def sample(self, pooled: torch.Tensor, circle: torch.Tensor, geo: Geometry | None = None, dn_scale=None) -> Annulus:
        """The annulus around the limb of ``circle`` in the normalised image pooled by ``pool`` ``(B, 1, H / p, W /
        p)`` (or in raw DN, with ``dn_scale`` the normalisation's factor: the Sobel kernels sum to zero, so the
        black level drops out): the picked pixels' planes, Sobel gradient and frame mask (:class:`Annulus`); ``geo``:
        the circle's :meth:`geometry` if already computed.

        The rays start from the limb centre and radius rounded to whole pooled pixels, so the picked pixels do not
        flicker with the last digits of the coarse circle (engines differ there by ~1e-4 px). The gradient is taken
        at the picked pixels only, from one gather of their 3 x 3 neighbourhoods (a convolution over the whole image
        cost onnxruntime ten times as much); the pixels' coordinates are computed, not looked up. Everything an
        iteration needs that does not depend on its circle is computed here once, so that an iteration's weights and
        its design are each one small matrix product over the picked pixels (:meth:`weights`, :meth:`fit`;
        onnxruntime's cost is per operator, about a microsecond each, and per element).
        """
        p = self.pool
        geo = self.geometry(circle) if geo is None else geo
        cidx = torch.round((geo.limb_centre - (p - 1) / 2.0) / p)
        origin = cidx * p + (p - 1) / 2.0  # the rays' origin: the limb centre rounded to a pooled pixel's centre
        rad = torch.clamp(torch.round(geo.limb_radius / p) * p, min=float(p))[:, :, None] + self.ray_offsets
        pos = origin[:, :, None, None] + rad[:, None] * self.ray_dirs  # (B, 2, M, L)
        hv, wv = self.valid_shape
        ij = torch.round((pos - (p - 1) / 2.0) / p)  # pooled column, row
        lim = torch.tensor([wv * 1.0, hv * 1.0], dtype=pos.dtype, device=pos.device)[None, :, None, None]
        ijc = torch.minimum(torch.clamp(ij, min=1.0), lim)  # one pixel in from the border: a whole 3 x 3 patch
        same = (ijc == ij).to(pooled.dtype).flatten(2)
        inside = same[:, 0] * same[:, 1]  # (B, K) (a product: onnxruntime reduces a short axis slowly)
        ijc = ijc.flatten(2)  # (B, 2, K) column, row
        centre_idx = (ijc[:, 1] * (wv + 2) + ijc[:, 0]).to(torch.int64)
        idx = (centre_idx[:, None, :] + self.patch_offsets[None, :, None]).flatten(1)  # (B, 9 K)
        patch = torch.gather(pooled.flatten(1), 1, idx).reshape(idx.shape[0], 9, -1)
        # Zero outside the frame, so that the inward gradient there is below the noise and gets no weight.
        sobel = self.sobel if dn_scale is None else self.sobel * dn_scale  # (folded into a constant on export)
        g = (sobel @ patch) * inside[:, None]  # (B, 2, K)
        xy = ijc * p + (p - 1) / 2.0
        uv = xy - origin[:, :, None]  # from the rays' origin: whole multiples of the pool, exact in float32
        xyn = (xy - self.intrinsics[2:, None]) / self.intrinsics[:2, None]
        s2 = _sum2(xyn * xyn)[:, None]
        ones = torch.ones_like(s2)
        return Annulus(
            xy=xy,
            uvu=torch.cat([uv, ones, _sum2(uv * uv)[:, None]], 1),
            ggu=torch.cat([g, ones, _sum2(g * -uv)[:, None]], 1),
            # h - 1 = |q| - 1 as s / (1 + sqrt(1 + s)): sqrt(1 + s) - 1 loses digits in float32.
            xynh=torch.cat([xyn, ones, s2 / (1.0 + torch.sqrt(1.0 + s2))], 1),
            origin=origin,
            inside=inside,
            one=ones[:, 0, :1],
        )

    def noise_level(self, pooled: torch.Tensor, dn_scale=None) -> torch.Tensor:
        """The pooled image's pixel noise ``(B, 1)`` (normalised units): the smallest standard deviation over blocks
        of ``16 / pool`` pooled pixels (a block of sky or night side; the limb's and the surface's structure only
        raise a block's), at least ``noise_floor`` (:data:`NOISE_FLOOR_DN` pooled). ``pooled`` in raw DN with
        ``dn_scale`` (:meth:`sample`): the blocks' means are then the black level's (one pooling for both), and a
        sky block's DN^2 of 10^2 - 10^3 against its variance of ~1 loses about 1e-5 of the variance to rounding."""
        k = max(1, 16 // self.pool)
        mean = nn.functional.avg_pool2d(pooled, k)
        var = torch.clamp((nn.functional.avg_pool2d(pooled * pooled, k) - mean * mean).amin((2, 3)), min=0.0)
        if dn_scale is not None:
            var = var * (dn_scale * dn_scale)
        return torch.sqrt(var + self.noise_floor * self.noise_floor)

    def weights(self, ann: Annulus, geo: Geometry, band_px: float, noise: torch.Tensor, evidence: bool = False):
        """Edge weights ``(B, 1, K)`` around the limb of the circle of ``geo`` (its :meth:`geometry`) with a gate of
        ``band_px``, and (``evidence``; else None) the edge evidence ``(B, 1)`` (:data:`EVIDENCE_RAYS`), given the
        annulus (:meth:`sample`) and the pooled image's pixel noise ``(B, 1)`` (:meth:`noise_level`).

        With ``d`` the limb centre from the rays' origin and ``(u, v)`` a pixel's offset from it, ``|p - c_e|^2 -
        r_e^2 = u^2 + v^2 - 2 d . (u, v) + |d|^2 - r_e^2`` and ``-g . (p - c_e) = -g . (u, v) + g . d``: each one
        product of a ``(B, 1, 4)`` row with a stack of the annulus' fixed planes (:class:`Annulus`)."""
        re = geo.limb_radius
        d = geo.limb_centre - ann.origin
        r2 = re * re
        coef_d = torch.cat([-2.0 * d, (d * d).sum(1, keepdim=True) - r2, ann.one], 1)[:, None]  # (B, 1, 4)
        dsq = coef_d @ ann.uvu  # |p - c_e|^2 - r_e^2, (B, 1, K)
        # The inward component above NOISE_SIGMAS times its noise (the projection on p - c_e carries |p - c_e| ~ r_e).
        coef_g = torch.cat([d, (-NOISE_SIGMAS * SOBEL_NOISE_GAIN) * noise * re, ann.one], 1)[:, None]
        inward = torch.relu(coef_g @ ann.ggu)
        # The gate exp(-dist^2 / (2 b^2)) with dist = (|p - c_e|^2 - r_e^2) / (2 r_e).
        w = inward * torch.exp(dsq * dsq * ((-0.125 / band_px**2) / r2)[:, :, None])
        strength = None
        if evidence:
            rays = self.ray_dirs.shape[2]
            dup = torch.clamp(re * (2.0 * math.pi / (self.pool * rays)), max=1.0)
            per_ray = w.reshape(w.shape[0], rays, -1).sum(2) / (re * RAY_CONTRAST)
            strength = torch.clamp(per_ray, max=1.0).sum(1, keepdim=True) * dup
        # Squared, relative to the frame's strongest edge: a dim stretch of limb (towards the cusps, where Basilisk's
        # zeroing of faint values eats the edge's outer half) counts less than a bright one.
        return w * w / (w.amax(2, keepdim=True) + EPS_WEIGHT), strength

    # -- the fit --------------------------------------------------------------------------------------------------

    def fit(self, ann: Annulus, w, circle, geo: Geometry, step_limit_px: float, terms: bool = False, evidence=None):
        """One horizon fit about ``circle`` ``(B, 3)`` (its :meth:`geometry` ``geo``) with weights ``w`` ``(B, 1, K)``
        on the annulus ``ann`` -> the new circle ``(B, 3)``.

        With ``terms``, also its statistical covariance ``(B, 3, 3)`` px^2 (before the error model; plus
        ``(EVIDENCE_RAYS / evidence)^EVIDENCE_POWER NO_EVIDENCE_VARIANCE_PX2`` on the diagonal, ``evidence``
        ``(B, 1)`` from :meth:`weights`), its arc
        covariance ``(B, 3, 3)`` px^2 per px^2 of an edge error common to the arc, and the arc's weighted centroid
        ``(B, 2)``.
        """
        a, t0, n_xy, mz = geo.a, geo.t, geo.n_xy, geo.mz
        # Design (xi, eta) = (x' - a) / t0 and residual e = h - n0 . q per pixel, as one product of a (B, 3, 4) matrix
        # with the planes (x', y', 1, h - 1); their weighted means, then the central moments about those means (two
        # passes: a short arc lies far from the circle's centre, where the moments about the centre cancel to the
        # arc's small spread and lose three digits of float32).
        inv_t = 1.0 / t0
        top = torch.cat([inv_t[:, :, None] * self.eye2, (a * -inv_t)[:, :, None], (a * 0.0)[:, :, None]], 2)
        coef = torch.cat([top, torch.cat([-n_xy, -mz, ann.one], 1)[:, None]], 1)  # (B, 3, 4)
        f = coef @ ann.xynh  # (B, 3, K): xi, eta, e
        sw = w.sum(2)  # (B, 1)
        s = torch.clamp(sw, min=EPS_WEIGHT)[:, :, None]
        # (A reshape, not a transpose: onnxruntime fuses a transpose into a slower matrix product.)
        mu = (f @ w.reshape(w.shape[0], -1, 1)) / s  # (B, 3, 1)
        fc = f - mu
        mom = ((fc * w) @ fc.transpose(1, 2)) / s  # (B, 3, 3) weighted central moments
        # The means and the six distinct moments as (B, 1) columns (one Split each rather than a Gather per element).
        xm, ym, em = mu.flatten(1).split(1, dim=1)
        m = mom.flatten(1).split(1, dim=1)
        mean = torch.cat([xm, ym], 1)
        cxx, cxy, cxe, cyy, cye, cee = m[0], m[1], m[2], m[4], m[5], m[8]
        # The step solves the 2 x 2 system with a small ridge (Levenberg-Marquardt): along a direction a short arc
        # leaves loose (variance of xi or eta below ~RIDGE, arcs under ~70 deg) the step shrinks instead of
        # amplifying float32 rounding into pixels; the information below keeps the unridged moments.
        rxx, ryy = cxx + RIDGE, cyy + RIDGE
        det = torch.clamp(rxx * ryy - cxy * cxy, min=EPS_DET)
        u = torch.cat([ryy * cxe - cxy * cye, rxx * cye - cxy * cxe], 1) / det  # t0 dn_xy
        u0 = em - (u * mean).sum(1, keepdim=True)  # dn_z + a . dn_xy
        dn = u / t0
        cand, tan2 = self.circle_from_cone(n_xy + dn, mz + u0 - (a * dn).sum(1, keepdim=True))
        new = circle + torch.clamp(cand - circle, -step_limit_px, step_limit_px)
        if not terms:
            return new
        fx = self.intrinsics[0]
        resid = torch.clamp(cee - (u * torch.cat([cxe, cye], 1)).sum(1, keepdim=True), min=0.0)
        resid = resid + (RESID_FLOOR_PX / fx) ** 2 * tan2
        # Effective pixel count, divided by how often one pooled pixel is picked: on a limb shorter than RAYS
        # pooled pixels (radius below pool RAYS / 2 pi, 81 px here) neighbouring rays pick the same pixels, which
        # the weights would count as independent evidence. (The CAD radius stands in for the limb's: they differ by
        # under 0.2 % here.)
        n_eff = sw * sw / ((w * w).sum(2) + EPS_WEIGHT**2)
        n_eff = n_eff * torch.clamp(circle[:, 2:] * (2.0 * math.pi / (self.pool * RAYS)), max=1.0)
        # Covariance of (u_x, u_y, u_0): (residual variance per effective pixel) times the inverse of the normal
        # matrix, in the centred form [[C^-1, -C^-1 m], [-m^T C^-1, 1 + m^T C^-1 m]] (m the means of xi, eta; C
        # their 2 x 2 covariance with the step's ridge, so that a frame without a limb gets C^-1 = I / RIDGE, not
        # 0 / 0, and every number stays far from float32's range): positive semi-definite by construction, no 3 x 3
        # inversion. The ridge bounds a short arc's loose direction at 1 / RIDGE; the coarse circle and the
        # outputs' arc term carry the rest. The factor (N_eff + 1) / N_eff grows without bound as the evidence
        # vanishes (capped in fit_covariance).
        i_xx, i_xy, i_yy = ryy / det, -cxy / det, rxx / det
        b_x = -(i_xx * xm + i_xy * ym)
        b_y = -(i_xy * xm + i_yy * ym)
        c_00 = 1.0 - (xm * b_x + ym * b_y)
        scale = resid * (n_eff + 1.0) / torch.clamp(n_eff * n_eff, min=1e-12)
        # At most 4^24 ~ 3e14: float32 keeps its range whatever the other factors.
        ratio = EVIDENCE_RAYS / torch.clamp(evidence, min=EVIDENCE_RAYS / 4)
        excess = torch.pow(ratio, float(EVIDENCE_POWER))
        cov_u = torch.cat([i_xx, i_xy, b_x, i_xy, i_yy, b_y, b_x, b_y, c_00], 1).reshape(-1, 3, 3)
        # Carried to (center_x, center_y, radius) by d(circle) / d(u) ~ diag(f_x / (t0 n_z), f_y / (t0 n_z),
        # f_x n_z / t0): the terms of order theta (the centre's angle off the axis, < 0.06 rad in the paper's
        # camera) left out change the sigmas by a few percent, which the calibration absorbs, and the mean not at
        # all.
        nz = 1.0 + mz
        jd = torch.cat([self.intrinsics[:2] / nz, self.intrinsics[:1] * nz], 1) * inv_t  # (B, 3)
        stat = cov_u * (scale * jd)[:, :, None] * jd[:, None, :]
        # Weak evidence: an isotropic variance (E_0 / E)^24 NO_EVIDENCE_VARIANCE_PX2 added (isotropic, since without
        # evidence no direction is known: scaling the fit's own covariance kept one direction of a few hot pixels'
        # or a noise frame's near-degenerate covariance, correlations 0.97 and more, tight).
        stat = stat + diag_embed3((excess * NO_EVIDENCE_VARIANCE_PX2).expand(-1, 3))
        # The same geometry for an edge error of 1 px common to the whole arc (N_eff = 1, no residual): how much a
        # systematic error of the limb (a crescent thinner than the blur, a faint cusp) moves this circle; short arcs
        # amplify it. Its diagonal enters the outputs' calibration.
        ja = jd * (t0 / self.intrinsics[0])
        arc_cov = cov_u * ja[:, :, None] * ja[:, None, :]
        return new, stat, arc_cov, mean

    def evidence(self, pooled: torch.Tensor, coarse: torch.Tensor, dn_scale=None):
        """The unrolled fits from ``coarse`` (a circle :meth:`plausible` has clamped): (the fit's circle ``(B, 3)``
        after the bias correction, its statistical and arc covariances ``(B, 3, 3)``, see :meth:`fit`)."""
        circle, stat, arc_cov, arc = self.arc_evidence(pooled, coarse, dn_scale)
        return circle - bias_features(arc) @ self.bias_coefficients, stat, arc_cov

    def arc_evidence(self, pooled: torch.Tensor, coarse: torch.Tensor, dn_scale=None):
        """As :meth:`evidence` without the bias correction, plus the arc's weighted centroid ``(B, 2)``
        (relative to the circle's centre, in radii) from which the correction is fitted."""
        geo = self.geometry(coarse)
        ann = self.sample(pooled, coarse, geo, dn_scale)
        noise = self.noise_level(pooled, dn_scale)
        circle = coarse
        for band in self.bands_px[:-1]:
            circle = self.fit(ann, self.weights(ann, geo, band, noise)[0], circle, geo, 2.0 * band)
            geo = self.geometry(circle)
        band = self.bands_px[-1]
        w, evidence = self.weights(ann, geo, band, noise, evidence=True)
        return self.fit(ann, w, circle, geo, 2.0 * band, terms=True, evidence=evidence)

    def forward(
        self, pooled: torch.Tensor, coarse: torch.Tensor, coarse_log_var: torch.Tensor, output_terms=None, dn_scale=None
    ):
        """Normalised image pooled by ``pool`` ``(B, 1, H / p, W / p)`` (or raw DN with ``dn_scale``, see
        :meth:`sample`), coarse circle ``(B, 3)`` px and its
        log-variance ``(B, 3)`` -> (refined circle ``(B, 3)`` px, its covariance ``(B, 3, 3)`` px^2, the fit's own
        circle ``(B, 3)``, the fit's arc covariance ``(B, 3, 3)`` px^2 per px^2, see :meth:`fit`).

        ``output_terms(fit_cov, arc_cov)`` -> the fit's calibrated covariance (the outputs' calibration,
        :meth:`marsopnav.model.network.MarsNet.calibrated_fit_covariance`) enters :meth:`combine`'s covariance; None:
        the fit's covariance as it is."""
        coarse = self.plausible(coarse)
        circle, stat, arc_cov = self.evidence(pooled, coarse, dn_scale)
        fit_cov = self.fit_covariance(stat)
        arc_cov = self.fit_covariance(arc_cov, calibrated=False)
        honest = fit_cov if output_terms is None else output_terms(fit_cov, arc_cov)
        mean, cov = self.combine(coarse, coarse_log_var, circle, fit_cov, honest)
        return mean, cov, circle, arc_cov

    def fit_covariance(self, stat: torch.Tensor, calibrated: bool = True) -> torch.Tensor:
        """The fit's covariance ``(B, 3, 3)`` px^2: ``k_noise`` times its statistical covariance plus the floor
        (``calibrated``; else the statistical part alone), each variance capped at ``MAX_FIT_VARIANCE_PX2`` by a
        diagonal congruence (which keeps it positive semi-definite): a frame without evidence leaves the coarse circle
        standing alone."""
        cov = self.fit_noise_scale * stat + torch.diag(self.fit_floor_px2) if calibrated else stat
        c = torch.sqrt(torch.clamp(MAX_FIT_VARIANCE_PX2 / diag3(cov), max=1.0))
        return cov * c[:, :, None] * c[:, None, :]

    @staticmethod
    def combine(coarse, coarse_log_var, fit, fit_cov, honest_cov=None):
        """Coarse circle (diagonal covariance ``D = exp(log_var)``) and fit circle (covariance ``S``) as two Gaussian
        measurements: (mean ``(B, 3)``, covariance ``(B, 3, 3)``) with the gain ``G = D (D + S)^-1``, which stays
        exact when the fit carries no information (``S`` huge: ``G`` -> 0), and the covariance in Joseph's form
        ``(I - G) D (I - G)^T + G S' G^T`` with ``S'`` the fit's calibrated covariance ``honest_cov`` (default
        ``S``): Joseph's form is the covariance of the combined circle for any gain, so the calibration of the fit
        (``S'``) never touches the coarse part, and a frame whose fit carries nothing returns the coarse sigmas."""
        d = torch.exp(torch.clamp(coarse_log_var, -20.0, 20.0))  # (B, 3): D's diagonal
        gain = d[:, :, None] * inverse3(fit_cov + diag_embed3(d))
        mean = coarse + (gain @ (fit - coarse)[:, :, None])[:, :, 0]
        rest = torch.eye(3, dtype=d.dtype, device=d.device) - gain
        honest = fit_cov if honest_cov is None else honest_cov
        return mean, (rest * d[:, None, :]) @ rest.transpose(1, 2) + gain @ honest @ gain.transpose(1, 2)


#: Features of the learned bias correction, see :func:`bias_features`.
BIAS_FEATURES = 9


def bias_features(arc):
    """The arc's weighted centroid ``c`` ``(B, 2)`` (relative to the circle's centre, in radii: 0 for a full limb,
    2 / pi for an even half, -> 1 for a short arc; its direction is the Sun's side) -> the features ``(B, 9)`` of the
    learned correction: ``1, c_x, c_y, c_x |c|^2, c_y |c|^2, c_x^2 - c_y^2, 2 c_x c_y, |c|^2, |c|^4``.

    Works on torch tensors and NumPy arrays. Why these: the fit's systematic error depends on which part of the
    limb is lit. The oblate limb against the spherical label shifts the centre towards the lit side and shrinks the
    radius by up to (a - b) when the Sun is across the pole's image, the reverse when along it (the cos 2 phi
    terms, the pole being near +-y in these jobs); faint stretches near the cusps and crescents thinner than the
    blur move the edge in or out with the arc's length (the |c| terms).
    """
    lib = torch if isinstance(arc, torch.Tensor) else np
    cx, cy = arc[:, 0:1], arc[:, 1:2]
    l2 = cx * cx + cy * cy
    return lib.concatenate([cx * 0 + 1, cx, cy, cx * l2, cy * l2, cx * cx - cy * cy, 2 * cx * cy, l2, l2 * l2], 1)


def _sum2(t: torch.Tensor) -> torch.Tensor:
    """``(B, 2, K)`` -> the sum of its two planes ``(B, K)`` (onnxruntime's ReduceSum over a short inner axis costs
    several elementwise operators)."""
    a, b = t.unbind(1)
    return a + b


def diag3(m: torch.Tensor) -> torch.Tensor:
    """The diagonals ``(B, 3)`` of ``(B, 3, 3)`` matrices (one strided slice of the flattened matrices: fewer graph
    operators than ``torch.diagonal``'s export)."""
    return m.flatten(1)[:, ::4]


def diag_embed3(v: torch.Tensor) -> torch.Tensor:
    """``(B, 3)`` -> the diagonal matrices ``(B, 3, 3)``."""
    return v[:, :, None] * torch.eye(3, dtype=v.dtype, device=v.device)


#: For the flattened symmetric 3 x 3 matrix ``a``: the cofactor ``C_ij = a[p] a[q] - a[r] a[s]`` with ``(p, q, r, s)``
#: the flat indices of ``a_{i+1, j+1}``, ``a_{i+2, j+2}``, ``a_{i+1, j+2}``, ``a_{i+2, j+1}`` (indices mod 3), as
#: four rows of nine: all nine cofactors from one gather.
_COFACTOR_INDEX = torch.tensor(
    [
        [3 * ((i + di) % 3) + (j + dj) % 3 for i in range(3) for j in range(3)]
        for di, dj in ((1, 1), (2, 2), (1, 2), (2, 1))
    ]
).flatten()


def inverse3(a: torch.Tensor) -> torch.Tensor:
    """Inverse of symmetric positive definite ``(B, 3, 3)`` matrices by the adjugate (ONNX has no Inverse op), after
    scaling to a unit diagonal (Jacobi), which keeps float32 accurate for the badly scaled sums met here."""
    r = torch.rsqrt(torch.clamp(diag3(a), min=1e-30))  # (B, 3)
    rr = r[:, :, None] * r[:, None, :]
    return _adjugate_inverse(a * rr) * rr


def _adjugate_inverse(a: torch.Tensor) -> torch.Tensor:
    flat = a.flatten(1)
    p, q, r, t = flat[:, _COFACTOR_INDEX.to(a.device)].reshape(-1, 4, 9).unbind(1)
    cof = p * q - r * t  # (B, 9): the cofactors, which for a symmetric matrix are its adjugate
    det = (flat[:, :3] * cof[:, :3]).sum(1, keepdim=True)
    return (cof / det).reshape(-1, 3, 3)
