name: pandaset_standard
dataset: pandaset
description: PandaSet standard setup (Tab. 4) — 55 training, 7 validation and 14 test sequences with semantic labels; Pandar64 only.
classes: [car, bicycle, motorcycle, truck, other-vehicle, person, road, road barriers, sidewalk, building, vegetation, terrain, background, traffic-sign]
parts:
  train:
    sequences: ["001", "002", "011", "013", "015", "016", "017", "024", "027", "028", "029", "030", "032", "033", "034", "035", "037", "038", "041", "042", "043", "046", "052", "053", "056", "057", "058", "064", "065", "066", "070", "071", "072", "077", "080", "084", "089", "090", "094", "095", "098", "101", "103", "105", "106", "109", "113", "115", "116", "117", "119", "120", "123", "139", "149"]
    scans: 4400
  val: {sequences: ["005", "021", "040", "067", "078", "110", "124"], scans: 560}
  test: {sequences: ["003", "019", "023", "039", "044", "054", "069", "073", "088", "097", "102", "112", "122", "158"], scans: 1120}
crop: {min: [-100.0, -100.0, -2.0], max: [100.0, 100.0, 10.0]}
voxel_size: 0.1
range_image: {fov_up: 15.0, fov_down: -25.0}
notes:
  - The paper states 4320/640/1120 train/val/test scans for PandaSet; the official code's sequence lists, used here, give 4400/560/1120 (one validation sequence differs, unknown which).
