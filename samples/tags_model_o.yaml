# camera intrinsics (handcli); K in px, dist = OpenCV k1 k2 p1 p2 k3 ..., pixel centres at integers
K:
- - 615.0
  - 0.0
  - 319.5
- - 0.0
  - 615.0
  - 239.5
- - 0.0
  - 0.0
  - 1.0
dist: []
width: 640
height: 480
source: samples/make_sample_tags.py (a rendered camera)
