"""Sim-to-real fidelity: the twin of a real frame, real-versus-render measurements and the validation report."""

#: The Viking mosaic's contrast exponent (``scene.albedo_map_contrast``) fitted on the real VMC frame by
#: ``marsopnav fit-camera`` jointly with the ``vmc`` preset (issue 14): the one value the haze fit
#: (``marsopnav fit-haze``), the twin's scene (:data:`marsopnav.fidelity.validate.REAL_FRAME_SCENE`) and
#: ``bench/haze_twin.py`` hold.
REAL_FRAME_MAP_CONTRAST = 0.35
