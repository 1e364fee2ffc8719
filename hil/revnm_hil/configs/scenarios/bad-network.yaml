# A congested radio link: delay with jitter (reorders), duplicates, held-back datagrams and
# the odd corrupted one (bit flips: bad_tag with a key, a decode error without).
description: delay, jitter, duplication, reordering, corruption
faults:
  - {target: link.both, type: delayed, delay: 0.008, jitter: 0.006}
  - {target: link.command, type: duplicate, probability: 0.05}
  - {target: link.state, type: reorder, probability: 0.03, hold: 0.075}
  - {target: link.command, type: garbage, probability: 0.01, bits: 3}
  - {target: link.state, type: off, start: 30, end: 30.5, name: state blackout}
