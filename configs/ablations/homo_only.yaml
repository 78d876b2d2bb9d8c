# Table 3, row 2: L_homo alone makes the pose (and the depth) metric; no teacher.
model:
  teacher: false
schedule:
  distill: {consist: 0.0, static_mask: false}
