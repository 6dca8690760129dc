"""PCB insertion of through-hole parts (MVDeepMDP / Bartyzel et al.): env, scene, variants, expert."""
