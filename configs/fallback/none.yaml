# Always follow the policy.
name: none
