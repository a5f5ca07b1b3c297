# Every stage's parameters, one section per stage (DESIGN §7). Any key can be overridden on the
# command line with --set section.key=value, and most have their own flag (see `sgf COMMAND --help`).
task:
  name: rendezvous
  n_agents: 5
  params: {}
