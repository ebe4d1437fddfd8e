"""``python -m studies.ten_users``: see ``studies.ten_users``."""
from studies.ten_users.cli import main

if __name__ == "__main__":  # spawned worker processes import this module too: only the main process runs
    main()
