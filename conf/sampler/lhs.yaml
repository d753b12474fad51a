# Latin hypercube (scipy.stats.qmc) over the box scene.bounds, stratified per internal block of 4096 samples.
name: lhs
scramble: true
