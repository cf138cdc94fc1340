# CENet (Cheng et al., ICME 2022) at the authors' SemanticKITTI configuration
# (huixiancheng/CENet config/arch/senet-2048p.yml): the 64 x 2048 model, width 128,
# ResNet-34's 3, 4, 6, 3 blocks, batch 6, one warm-up epoch then a cosine from 0.01 down
# to 0.0001, weight decay 0.0001, Lovász weighted 1.5. Their image size, field of view,
# channels, normalisation, heads, loss weights, augmentation and k-NN parameters are the
# defaults of `options` (methods/rangeview/cenet.py, CENetOptions).
#
# Where the harness differs from the authors' training:
# - Optimiser: SGD with momentum 0.9 as theirs, each warm-up rising from their min_lr 0.0001
#   (optim.warmup_start; the engine's default is 0). The toy setup and the CPU variant train
#   with AdamW (a few epochs only).
# - Schedule: as theirs (options.stages=three): 64 x 512 for 100 epochs (two cosine cycles
#   of 50), then 64 x 1024 and 64 x 2048 for 30 epochs each, each stage from the last one's
#   weights with a fresh optimiser and schedule (kitti.sh): 160 epochs in all, a budget's
#   steps split 100 : 30 : 30. They carry each stage's best-validation weights, the harness
#   its last ones (options.stage_start=last, the only value: validation is the reported
#   part, and a run has no held-out part to select on). options.stages=one trains the 64 x 2048 stage alone (with
#   train.epochs=30, the harness's schedule before issue 36).
# - Outputs: their 20 outputs include SemanticKITTI's "unlabeled" (options.unlabeled_output);
#   it is trained as theirs (weight 0, empty pixels on it) and never predicted.
#
# PandaSet (no configuration of the authors'): the Pandar64 has 64 beams, so the image keeps
# 64 rows, over the split's range_image field of view (+15 / -25 degrees, the sensor's
# nominal one), and the authors' 2048 columns (the Pandar64 turns 1,800 steps a sweep, so
# no azimuth step shares a column). Sensor means / spreads and class frequencies are
# measured on pandaset_002's training scans (datasets: below). In the ego frame of the
# harness's PandaSet reader about 30 % of a frame's points are the nearest of their pixel;
# the others are still scored, through their pixel (k-NN or nearest).
recipe:
  model: {depth: 16, channels: 128, drop_path: 0.0}
  data: {max_points: null, drop_unlabeled: false}  # unused: the range image keeps every point
  train: {epochs: 160, batch_size: 6}  # the three stages' 100 + 30 + 30
  optim: {optimizer: sgd, momentum: 0.9, lr: 0.01, final_lr: 0.0001, warmup_epochs: 1.0,
          warmup_start: 0.0001, weight_decay: 0.0001, lovasz_weight: 1.5}
  # The authors' augmentation: rotation and y mirror (here) with translation and point
  # dropping (options); no scaling.
  augment: {rotation: true, flip: true, scale: false}
datasets:
  # Sensor means and spreads of range, x, y, z, intensity (options.normalise) and each
  # class's share of all points (options.class_weighting: 1 / (share + epsilon)).
  semantickitti:
    # The authors' (config/arch/senet-2048p.yml's sensor img_means / img_stds; the shares are
    # config/labels/semantic-kitti.yaml's `content` summed over the raw ids of each class).
    options:
      sensor_means: [11.71279, -0.1023471, 0.4952, -1.0545, 0.2877]
      sensor_spreads: [10.24, 12.295865, 9.4287, 0.8643, 0.1450]
      class_frequencies: {car: 0.042607828674502385, bicycle: 0.00016609538710764618,
        motorcycle: 0.00039838616015114444, truck: 0.0021649398241338114,
        other-vehicle: 0.0018070552978863615, person: 0.0003375832743104974,
        bicyclist: 0.00012711105887399155, motorcyclist: 3.746106399997359e-05,
        road: 0.19879647126983288, parking: 0.014717169549888214, sidewalk: 0.14392298360372,
        other-ground: 0.0039048553037472045, building: 0.1326861944777486,
        fence: 0.0723592229456223, vegetation: 0.26681502148037506,
        trunk: 0.006035012012626033, terrain: 0.07814222006271769, pole: 0.002855498193863172,
        traffic-sign: 0.0006155958086189918}
  pandaset:
    # No configuration of the authors': measured once on pandaset_002's 48 training scans
    # (Pandar64 points in the ego frame, intensity 0-255); the means and spreads over the
    # occupied pixels of the 64 x 2048 image over +15 / -25 degrees, the shares over all points
    # (`harness splits measure pandaset_002 --root ... --image 64x2048` gives them again).
    options:
      sensor_means: [19.5719, -3.9824, 0.8608, 1.1424, 13.6976]
      sensor_spreads: [17.0043, 15.045, 20.6219, 1.6378, 27.2883]
      class_frequencies: {car: 0.1826, bicycle: 0.0, motorcycle: 0.0007529, truck: 0.01364,
        other-vehicle: 0.0156, person: 0.001042, road: 0.1381, road barriers: 0.0003704,
        sidewalk: 0.01471, building: 0.3435, vegetation: 0.03251, terrain: 0.0001691,
        background: 0.2496, traffic-sign: 0.0009309}
setups:
  small-data: {}
  kitti-standard: {}
  toy:
    # The toy sensor has 32 beams and 512 azimuth steps: a 32 x 512 image, a narrow network.
    model: {depth: 4, channels: 16}
    options: {height: 32, width: 512}
    train: {epochs: 10, batch_size: 2}
    optim: {optimizer: adamw, warmup_epochs: 1.0}
