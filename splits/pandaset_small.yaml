name: pandaset_small
dataset: pandaset
description: PandaSet small-data setup of the 3PNet paper (Tab. 2) — train on sequences 030, 072, 115; Pandar64 only.
classes: [car, bicycle, motorcycle, truck, other-vehicle, person, road, road barriers, sidewalk, building, vegetation, terrain, background, traffic-sign]
parts:
  train: {sequences: ["030", "072", "115"], scans: 240}
  val: {sequences: ["005", "021", "040", "067", "078", "110", "124"], scans: 560}
  test: {sequences: ["003", "019", "023", "039", "044", "054", "069", "073", "088", "097", "102", "112", "122", "158"], scans: 1120}
crop: {min: [-100.0, -100.0, -2.0], max: [100.0, 100.0, 10.0]}
voxel_size: 0.1
range_image: {fov_up: 15.0, fov_down: -25.0}
notes:
  - The paper states 4320/640/1120 train/val/test scans for PandaSet; the official code's sequence lists, used here, give 4400/560/1120 (one validation sequence differs, unknown which).
