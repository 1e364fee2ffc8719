# The evaluation's degraded network (revnm_tools.evaluation --faults net5): 5 % random
# (Bernoulli) datagram loss and a 10 ms +- 5 ms delay (jitter, so datagrams may reorder), in
# both directions (states and commands), for the whole run.
description: 5 % loss and 10 +- 5 ms jitter, both directions
faults:
  - {target: link.both, type: intermittent, probability: 0.05, name: net5 loss}
  - {target: link.both, type: delayed, delay: 0.010, jitter: 0.005, name: net5 jitter}
