# Independent uniform samples in the box scene.bounds (one generator per internal block of 4096).
name: uniform
