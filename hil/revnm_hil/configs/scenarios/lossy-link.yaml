# 2 % random loss both ways all run (the rate PROTOCOL.md sizes the 250 ms watchdog for),
# then 10 s of bursty loss on the commands (Gilbert-Elliott: bursts of 1 / p_exit = 4
# datagrams on average, stationary loss p_enter / (p_enter + p_exit) = 9 %).
description: lossy link, random then bursty
faults:
  - {target: link.both, type: intermittent, probability: 0.02}
  - {target: link.command, type: burst, p_enter: 0.025, p_exit: 0.25, start: 10, end: 20}
