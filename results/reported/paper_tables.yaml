# Numbers reported in the 3PNet paper (Mosco et al.), transcribed once from its LaTeX source
# (../shared/reference/3pnet-paper.tex). Tables are keyed by the paper's label without `tab:`.
# iou: per-class IoU in % in the table's column order; null = the paper's \xmark (class absent
# from training). miou: the printed mIoU. own: the paper's own (shaded) rows. part: validation or
# test half of Tab. 2. rule_before: the table has a horizontal rule above this row. method: plain
# text (†, ² as such), escaped for LaTeX and Markdown when a table is rendered.
# These are reported figures, never results of this harness; tables label them so.

per_class:
  val-semantickitti-sdata:
    split: kitti_small
    part: val
    classes: [car, bicycle, motorcycle, truck, other-vehicle, person, bicyclist, motorcyclist, road, parking, sidewalk, other-ground, building, fence, vegetation, trunk, terrain, pole, traffic-sign]
    rows:
      - method: "RangeFormer"
        citation: kong2023rethinking
        miou: 15.6
        iou: [47.9, null, null, null, 0.2, 0.1, null, null, 62.5, 0.1, 27.9, 1.3, 26.6, 1.8, 57.4, 2.6, 41.1, 15.6, 11.8]
      - method: "2DPASS*"
        citation: yan20222dpass
        miou: 18.9
        iou: [43.7, null, null, null, 0.3, 7.6, null, null, 31.4, 0.4, 28.2, 0.2, 44.4, 8.4, 72.7, 13.5, 53.1, 27.0, 27.3]
      - method: "FRNet"
        citation: xu2023frnet
        miou: 22.0
        iou: [71.3, null, null, null, 0.6, 0.1, null, null, 65.2, 0.2, 47.4, 1.9, 52.3, 2.0, 76.8, 2.2, 59.5, 14.5, 24.3]
      - method: "Cylinder3D"
        citation: zhu2021cylindrical
        miou: 23.7
        iou: [68.7, null, null, null, 0.8, 1.7, null, null, 64.0, 0.3, 44.3, 1.1, 57.5, 8.5, 78.8, 16.4, 57.9, 24.6, 25.3]
      - method: "WaffleIron"
        citation: puy2023using
        miou: 24.6
        iou: [86.8, null, null, null, 0.1, 1.5, null, null, 60.8, 0.9, 43.6, 0.5, 55.1, 4.8, 82.0, 18.7, 67.6, 25.5, 19.2]
      - method: "WaffleAndRange"
        citation: fusaro2024exploiting
        miou: 24.9
        iou: [86.4, null, null, null, 0.2, 1.2, null, null, 61.9, 0.5, 47.3, 0.5, 55.9, 4.7, 80.4, 18.5, 66.9, 24.9, 23.4]
      - method: "3PNet (Our)"
        own: true
        miou: 26.8
        iou: [83.9, null, null, null, 1.3, 0.2, null, null, 68.3, 0.5, 44.5, 0.7, 64.2, 12.8, 81.4, 18.6, 66.4, 33.8, 32.7]
      - method: "3PNet + CutMix (Our)"
        own: true
        rule_before: true
        miou: 27.8
        iou: [87.9, null, null, null, 5.5, 14.8, null, null, 63.7, 1.6, 48.1, 0.7, 60.7, 9.2, 82.2, 19.5, 64.8, 41.4, 28.0]
  pandaset-smalldata:
    split: pandaset_small
    classes: [car, bicycle, motorcycle, truck, other-vehicle, person, road, road barriers, sidewalk, building, vegetation, terrain, background, traffic-sign]
    rows:
      - method: "RangeFormer"
        citation: kong2023rethinking
        part: validation
        miou: 21.7
        iou: [62.1, null, null, 0.0, 7.6, 1.3, 67.6, 0.0, 34.9, 55.4, 44.0, 10.3, 18.9, 1.7]
      - method: "Cylinder3D"
        citation: zhu2021cylindrical
        part: validation
        miou: 32.5
        iou: [85.3, null, null, 0.1, 6.0, 40.6, 77.3, 0.0, 45.1, 74.7, 69.4, 19.1, 34.7, 2.6]
      - method: "2DPASS*"
        citation: yan20222dpass
        part: validation
        miou: 33.5
        iou: [87.9, null, null, 0.0, 27.1, 50.2, 76.6, 0.0, 48.1, 74.1, 68.5, 15.1, 31.7, 0.2]
      - method: "WaffleIron"
        citation: puy2023using
        part: validation
        miou: 34.4
        iou: [85.0, null, null, 0.0, 17.5, 38.5, 78.8, 0.0, 44.6, 77.1, 75.5, 21.7, 39.3, 1.9]
      - method: "WaffleAndRange"
        citation: fusaro2024exploiting
        part: validation
        miou: 34.4
        iou: [85.0, null, null, 0.0, 21.0, 29.6, 79.6, 0.0, 48.8, 78.6, 75.3, 20.5, 39.6, 3.3]
      - method: "3PNet (Our)"
        part: validation
        own: true
        miou: 34.6
        iou: [87.0, null, null, 0.0, 23.8, 31.2, 80.8, 0.0, 56.3, 77.4, 74.9, 13.2, 38.5, 1.0]
      - method: "RangeFormer"
        citation: kong2023rethinking
        part: test
        miou: 21.7
        iou: [60.8, null, null, 0.0, 3.8, 1.1, 68.5, 0.6, 32.6, 43.9, 48.2, 12.6, 23.0, 8.9]
      - method: "Cylinder3D"
        citation: zhu2021cylindrical
        part: test
        miou: 34.8
        iou: [86.1, null, null, 0.0, 43.3, 45.4, 76.1, 0.3, 36.9, 68.4, 67.3, 21.6, 40.3, 2.2]
      - method: "2DPASS*"
        citation: yan20222dpass
        part: test
        miou: 35.4
        iou: [85.9, null, null, 0.0, 55.3, 48.5, 77.5, 0.4, 40.6, 64.9, 64.8, 17.9, 37.5, 1.7]
      - method: "WaffleIron"
        citation: puy2023using
        part: test
        miou: 36.4
        iou: [86.8, null, null, 0.0, 48.7, 24.8, 79.8, 0.0, 44.4, 73.8, 76.3, 27.5, 44.8, 2.5]
      - method: "WaffleAndRange"
        citation: fusaro2024exploiting
        part: test
        miou: 36.4
        iou: [84.8, null, null, 0.0, 44.3, 25.9, 79.2, 0.6, 45.9, 73.9, 76.6, 28.6, 45.0, 4.8]
      - method: "3PNet (Our)"
        part: test
        own: true
        miou: 36.9
        iou: [86.1, null, null, 0.0, 48.0, 38.3, 80.4, 0.6, 50.3, 72.2, 75.7, 20.8, 42.3, 2.5]
  test-semantickitti:
    split: kitti_standard
    part: test
    classes: [car, bicycle, motorcycle, truck, other-vehicle, person, bicyclist, motorcyclist, road, parking, sidewalk, other-ground, building, fence, vegetation, trunk, terrain, pole, traffic-sign]
    rows:
      - method: "CENet"
        citation: cheng2022cenet
        miou: 64.7
        iou: [91.9, 58.6, 50.3, 40.6, 42.3, 68.9, 65.9, 43.5, 90.3, 60.9, 75.1, 31.5, 91.0, 66.2, 84.5, 69.7, 70.0, 61.5, 67.6]
      - method: "SPVNAS"
        citation: tang2020searching
        miou: 66.4
        iou: [97.3, 51.5, 50.8, 59.8, 58.8, 65.7, 65.2, 43.7, 90.2, 67.6, 75.2, 16.9, 91.3, 65.9, 86.1, 73.4, 71.0, 64.2, 66.9]
      - method: "2DPASS*"
        citation: yan20222dpass
        miou: 67.4
        iou: [96.3, 51.1, 55.8, 54.9, 51.6, 76.8, 79.8, 30.3, 89.8, 62.1, 73.8, 33.5, 91.9, 68.7, 86.5, 72.3, 71.3, 63.7, 70.2]
      - method: "(AF)²-S3Net"
        citation: cheng2021af2s3net
        miou: 69.7
        iou: [94.5, 65.4, 86.8, 39.2, 41.1, 80.7, 80.4, 74.3, 91.3, 68.8, 72.5, 53.5, 87.9, 63.2, 70.2, 68.5, 53.7, 61.5, 71.0]
      - method: "RetSeg3D"
        citation: erabati2025retseg3d
        miou: 70.3
        iou: [97.3, 67.4, 69.2, 52.2, 63.2, 77.0, 76.1, 54.7, 90.1, 68.7, 74.5, 21.9, 92.9, 69.9, 84.6, 72.8, 68.8, 64.0, 69.8]
      - method: "RPVNet"
        citation: xu2021rpvnet
        miou: 70.3
        iou: [97.6, 68.4, 68.7, 44.2, 61.1, 75.9, 74.4, 43.4, 93.4, 70.3, 80.7, 33.3, 93.5, 72.1, 86.5, 75.1, 71.7, 64.8, 61.4]
      - method: "SDSeg3D"
        citation: li2022self
        miou: 70.4
        iou: [97.4, 58.7, 54.2, 54.9, 65.2, 70.2, 74.4, 52.2, 90.9, 69.4, 76.7, 41.9, 93.2, 71.1, 86.1, 74.3, 71.1, 65.4, 70.6]
      - method: "WaffleIron"
        citation: puy2023using
        miou: 70.8
        iou: [97.2, 70.0, 69.8, 40.4, 59.6, 77.1, 75.5, 41.5, 90.6, 70.4, 76.4, 38.9, 93.5, 72.3, 86.7, 75.7, 71.7, 66.2, 71.9]
      - method: "3PNet (Our)"
        own: true
        miou: 70.9
        iou: [97.0, 68.0, 67.5, 50.0, 60.5, 76.2, 72.3, 43.1, 92.9, 69.7, 79.9, 37.4, 92.8, 71.4, 85.9, 74.7, 70.5, 66.5, 71.9]
  test-pandaset:
    split: pandaset_standard
    part: test
    classes: [car, bicycle, motorcycle, truck, other-vehicle, person, road, road barriers, sidewalk, building, vegetation, terrain, background, traffic-sign]
    rows:
      - method: "RangeFormer"
        citation: kong2023rethinking
        modalities: L
        reproduced_with_public_code: true
        miou: 47.1
        iou: [86.8, 17.3, 14.1, 13.7, 26.9, 47.2, 86.3, 14.1, 62.7, 79.8, 76.0, 55.9, 53.5, 24.4]
      - method: "Cylinder3D"
        citation: zhu2021cylindrical
        modalities: L
        reproduced_with_public_code: true
        miou: 61.1
        iou: [95.4, 26.2, 30.0, 36.9, 70.2, 74.5, 89.9, 19.8, 68.9, 88.0, 86.3, 61.7, 66.3, 29.8]
      - method: "WaffleAndRange"
        citation: fusaro2024exploiting
        modalities: L
        reproduced_with_public_code: true
        miou: 62.8
        iou: [94.7, 44.4, 34.2, 42.0, 59.5, 80.5, 91.9, 26.9, 71.1, 88.1, 88.3, 63.8, 68.7, 24.8]
      - method: "Lidar3DSeg"
        citation: duerr2021decoupled
        modalities: L
        miou: 63.1
        iou: [95.8, 41.9, 45.8, 55.2, 61.3, 65.5, 96.2, 25.4, 72.5, 86.8, 88.8, 64.4, 68.6, 15.6]
      - method: "WaffleIron"
        citation: puy2023using
        modalities: L
        reproduced_with_public_code: true
        miou: 63.7
        iou: [94.7, 40.3, 40.8, 42.4, 67.2, 79.3, 91.5, 27.1, 72.2, 87.8, 88.0, 65.4, 68.8, 25.9]
      - method: "2DPASS"
        citation: yan20222dpass
        modalities: L
        reproduced_with_public_code: true
        miou: 64.2
        iou: [95.7, 51.7, 42.6, 43.8, 74.1, 80.2, 90.2, 15.8, 67.4, 87.6, 87.3, 60.7, 68.0, 33.7]
      - method: "SPVCNN"
        citation: tang2020searching
        modalities: L
        miou: 64.7
        iou: [95.8, 38.1, 46.3, 44.0, 74.1, 78.6, 91.2, 28.3, 70.3, 87.2, 87.5, 61.5, 67.5, 35.6]
      - method: "3PNet (Our)"
        modalities: L
        own: true
        miou: 65.2
        iou: [95.0, 44.6, 46.5, 49.0, 71.7, 78.8, 90.7, 23.0, 73.1, 87.5, 88.7, 66.9, 67.3, 30.3]
      - method: "LaserNet++"
        citation: meyer2019sensor
        modalities: L+C
        rule_before: true
        miou: 59.7
        iou: [94.4, 23.6, 38.5, 27.3, 72.1, 61.2, 95.2, 26.6, 72.3, 85.5, 90.6, 62.7, 67.7, 18.1]
      - method: "TemporalLidarSeg"
        citation: duerr2020lidar
        modalities: L+M
        miou: 60.0
        iou: [93.7, 33.6, 38.0, 37.1, 59.9, 72.0, 91.1, 14.6, 70.6, 88.2, 88.4, 63.8, 68.4, 20.7]
      - method: "Fusion3DSeg"
        citation: duerr2021decoupled
        modalities: L+C
        miou: 65.2
        iou: [96.4, 46.8, 49.1, 52.9, 71.3, 65.6, 97.1, 30.5, 73.0, 87.2, 90.8, 64.3, 69.0, 19.4]
      - method: "PyFu"
        citation: schieber2022deep
        modalities: L+C
        miou: 67.8
        iou: [96.5, 39.6, 49.0, 75.3, 82.2, 67.2, 96.3, 39.6, 71.4, 87.7, 90.8, 60.6, 70.5, 22.7]
      - method: "MemorySeg"
        citation: li2023memoryseg
        modalities: L+M
        miou: 70.3
        iou: [97.2, 60.2, 58.4, 62.9, 74.3, 82.6, 92.1, 27.7, 74.1, 89.4, 90.7, 64.9, 72.8, 36.4]

# Tab. 5 (ablation-study): 3PNet on SemanticKITTI small data, validation mIoU.
ablation-study:
  split: kitti_small
  switches: [gate, layer_skip, polar, instance_cutmix, geometry_aware]
  rows:
    - {switches: [false, false, false, false, false], miou: 25.8}
    - {switches: [true, false, false, false, false], miou: 26.0}
    - {switches: [false, true, false, false, false], miou: 26.1}
    - {switches: [true, true, false, false, false], miou: 26.2}
    - {switches: [true, true, true, false, false], miou: 26.8}
    - {switches: [true, true, true, true, false], miou: 27.6}
    - {switches: [true, true, true, true, true], miou: 27.8}

# Tab. 6 (augmentation_comparison): validation mIoU on SemanticKITTI small data without
# Instance CutMix (baseline), with it (cutmix) and with its geometry-aware variant.
augmentation_comparison:
  split: kitti_small
  rows:
    - {method: RangeFormer, citation: kong2023rethinking, full_pc: true, baseline: 15.6, cutmix: 16.9, geometry_aware: 16.4}
    - {method: 2DPASS, citation: yan20222dpass, full_pc: true, baseline: 18.9, cutmix: 20.1, geometry_aware: 20.5}
    - {method: Cylinder3D, citation: zhu2021cylindrical, full_pc: true, baseline: 24.3, cutmix: 25.4, geometry_aware: 26.0}
    - {method: WaffleIron, citation: puy2023using, full_pc: false, baseline: 24.6, cutmix: 25.3, geometry_aware: 25.0}
    - {method: WaffleIron, citation: puy2023using, full_pc: true, baseline: 25.3, cutmix: 26.3, geometry_aware: 26.6}
    - {method: WaffleAndRange, citation: fusaro2024exploiting, full_pc: false, baseline: 24.9, cutmix: 25.9, geometry_aware: 25.7}
    - {method: WaffleAndRange, citation: fusaro2024exploiting, full_pc: true, baseline: 25.5, cutmix: 26.6, geometry_aware: 26.8}
    - {method: 3PNet (Our), own: true, full_pc: true, baseline: 26.5, cutmix: 27.6, geometry_aware: 27.8}

# Tab. 7 (inference-time): milliseconds per scan on the SemanticKITTI validation set, one A40.
inference-time:
  device: NVIDIA A40
  rows:
    - {method: Cylinder3D, ms: 139}
    - {method: "WaffleIron†", note: layers merged for inference, ms: 184}
    - {method: WaffleIron, ms: 250}
    - {method: 3PNet (Our), own: true, ms: 234}
