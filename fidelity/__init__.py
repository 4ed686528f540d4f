"""Sim-to-real fidelity: the twin of a real frame, real-versus-render measurements and the validation report."""
