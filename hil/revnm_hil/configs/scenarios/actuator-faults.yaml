# The boom spool sticks where it is at 10 s (the boom keeps whatever speed it had, whatever
# the commands), the arm spool sticks centred at 20 s, and the pump fails at 30 s.
description: stuck valves and pump failure
faults:
  - {target: valve.boom, type: stuck, start: 10, end: 15}
  - {target: valve.arm, type: stuck, position: 0.0, start: 20, end: 25}
  - {target: pump, type: off, start: 30, end: 35}
