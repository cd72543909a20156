# A garden: three flowers side by side in frame 'garden', each its own asagao_sim node
# (own name, own /<name>/flower Marker, own gammas: the paper's Fig. 9 comparison as a
# garden). Bases 80 mm apart, beyond the 77.5 mm at which two blooms' bounding spheres
# touch, so no contact between flowers can happen and none is tested. Each flower its own
# seed: three plants, not one plant three times (natural variation, msg_docs/asagao_sim.md).
#   all three and the recorder:  python -m asagao_ros.run_all --params-file params/garden.yaml
#   one of them:  ros2 run asagao_ros asagao_sim --ros-args -r __node:=asagao_b --params-file params/garden.yaml
/**:
  ros__parameters:
    scene: 'flower'
    frame_id: 'garden'
    gamma_outer: 0.05
/asagao_a:
  ros__parameters:
    seed: 0
    position_m: [0.0, 0.0, 0.0]
    gamma_inner: 0.7
/asagao_b:
  ros__parameters:
    seed: 1
    position_m: [0.08, 0.0, 0.0]
    gamma_inner: 0.5
/asagao_c:
  ros__parameters:
    seed: 2
    position_m: [0.04, 0.069282, 0.0]
    gamma_inner: 0.3
