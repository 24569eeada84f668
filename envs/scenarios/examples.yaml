# Example scenario file (design section 4). Validate with:
#   sim-eval validate envs/scenarios/examples.yaml
scenarios:
  - id: curb-behind-red-car        # unique within the file
    family: curbside               # curbside | parking
    seed: 3
    camera: {width: 1600, height: 900}      # optional override
    ego: {speed_mps: 8.0}                   # optional: lane, s_m
    traffic: {count: 2, speed_mps: 9.0}     # optional moving vehicles
    landmarks:
      - {id: a, category: car, color: red, side: right, s_m: 35}
      - {id: b, category: pedestrian, side: left, s_m: 28}
      - {id: c, category: truck, color: white, side: right, s_m: 60}
    instruction: "Park behind the red car on the right."
    targets:                       # [] means no-target
      - {relation: behind, landmark: a}
    max_steps: 150                 # control steps (policy frequency)

  - id: curb-behind-any-blue-car   # two blue cars on the right: either region is correct
    family: curbside
    seed: 4
    type: multi-target
    landmarks:
      - {id: car1, category: car, color: blue, side: right, s_m: 30}
      - {id: car2, category: car, color: blue, side: right, s_m: 62}
      - {id: cone, category: cone, side: right, s_m: 48, place: curb}
      - {id: walker, category: pedestrian, color: green, side: left, s_m: 40}
    instruction: "Pull over behind a blue car on the right."
    targets:
      - {relation: behind, landmark: car1}
      - {relation: behind, landmark: car2}
    max_steps: 180

  - id: curb-no-yellow-bus         # the instruction names nothing in the scene
    family: curbside
    seed: 5
    type: no-target
    ego: {speed_mps: 7.0}
    landmarks:
      - {id: a, category: bus, color: white, side: right, s_m: 45}
      - {id: b, category: cyclist, color: black, side: left, s_m: 30}
    instruction: "Stop behind the yellow bus."
    targets: []
    max_steps: 150

  - id: park-left-of-white-car
    family: parking
    seed: 6
    type: single-target
    ego: {speed_mps: 4.0}
    landmarks:                     # parking: spot: [row, index]; row 0 left, 1 right
      - {id: a, category: car, color: white, spot: [1, 4]}
      - {id: b, category: car, color: black, spot: [1, 6]}
      - {id: c, category: van, color: silver, spot: [0, 5]}
    instruction: "Park in the spot to the left of the white car."
    targets:
      - {relation: left_of, landmark: a}
    max_steps: 200

generate:                          # procedural suite
  family: curbside
  count: 100
  seed: 0
  mix: {no-target: 0.3, single-target: 0.5, multi-target: 0.2}
