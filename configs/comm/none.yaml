# No communication: each agent keeps only what it saw itself.
name: none
