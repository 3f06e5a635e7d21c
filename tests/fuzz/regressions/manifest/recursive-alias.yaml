jobs: &a [*a]
