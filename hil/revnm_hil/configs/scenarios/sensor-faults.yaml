# One sensor fault after another on a 60 s run. nan / off / out_of_range raise status bit 4
# (the controller must hold and re-arm); stuck, slow, delayed and wrong are not detectable
# by the cab and go out as plausible values.
description: sensor faults
faults:
  - {target: sensor.q.boom, type: stuck, start: 5, end: 8}
  - {target: sensor.p.*, type: garbage, std: 3.0e5, start: 10, end: 11, name: pressure noise burst}
  - {target: sensor.q.arm, type: nan, start: 15, end: 15.5}
  - {target: sensor.pump.p, type: out_of_range, start: 20, end: 21}
  - {target: sensor.q.arm, type: wrong, offset: 0.02, start: 25, end: 30}
  - {target: sensor.q.*, type: delayed, periods: 4, start: 35, end: 40}
  - {target: sensor.q.boom, type: slow, periods: 10, start: 45, end: 50}
  - {target: sensors, type: off, start: 55, end: 55.4, name: sensor bus dropout}
  - {target: sensor.q.boom, type: nan, duty: 0.05, start: 57, name: intermittent boom angle}
