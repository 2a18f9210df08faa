# All agents share maps every step, at any distance (an upper bound on comm).
name: global
