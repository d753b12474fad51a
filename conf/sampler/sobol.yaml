# Scrambled Sobol' sequence (scipy.stats.qmc) over the box scene.bounds; sample i is point i (fast_forward).
name: sobol
scramble: true
