# One site for a trial: a secured router, a simulated plant (mill, gain-g21 at 60x real
# time) and a monitor. The `certs` service makes TEST certificates on first start (never
# for production: a site mounts its own PKI's certificates on /etc/mpm/certs instead and
# drops that service). Passwords here are trial values: change them with credentials.txt.
# Signing keys are made on first use in the `keys` volume that sim and monitor share (one
# trust domain for the trial; a real site gives each role its own keys and trust lists).
#   docker compose -f deploy/compose/compose.yaml up --build
name: mpm-site

services:
  certs:
    image: mpm-monitor:latest
    build:
      context: ../..
      dockerfile: deploy/container/Containerfile
    command: ["certs", "/var/lib/mpm/certs", "--host", "router", "--host", "localhost"]
    volumes:
      - certs:/var/lib/mpm/certs
    restart: "no"

  router:
    image: mpm-monitor:latest
    command:
      - "router"
      - "--config"
      - "/etc/mpm/site/site-router.json5"
      - "--cfg"
      - 'transport/auth/usrpwd/password:"trial-router-site-a"'
    ports:
      - "7447:7447"
    volumes:
      - certs:/etc/mpm/certs:ro
      - ./:/etc/mpm/site:ro
    depends_on:
      certs:
        condition: service_completed_successfully
    read_only: true
    tmpfs:
      - /tmp
    cap_drop: ["ALL"]
    security_opt: ["no-new-privileges:true"]
    restart: unless-stopped

  sim:
    image: mpm-monitor:latest
    command: ["sim", "gain-g21", "--plant", "mill", "--speed", "60", "--config", "/etc/mpm/site/sim.toml"]
    environment:
      MPM_KEY_DIR: /var/lib/mpm/keys
    volumes:
      - certs:/etc/mpm/certs:ro
      - ./:/etc/mpm/site:ro
      - keys:/var/lib/mpm/keys
    depends_on:
      - router
    read_only: true
    tmpfs:
      - /tmp
    cap_drop: ["ALL"]
    security_opt: ["no-new-privileges:true"]
    restart: unless-stopped

  monitor:
    image: mpm-monitor:latest
    command:
      - "monitor"
      - "--config"
      - "/etc/mpm/site/monitor.toml"
      - "--state-dir"
      - "/var/lib/mpm/state"
      - "--member"
      - "monitor-1"
    environment:
      MPM_KEY_DIR: /var/lib/mpm/keys
    volumes:
      - certs:/etc/mpm/certs:ro
      - ./:/etc/mpm/site:ro
      - monitor-state:/var/lib/mpm
      - keys:/var/lib/mpm/keys
    depends_on:
      - router
    read_only: true
    tmpfs:
      - /tmp
    cap_drop: ["ALL"]
    security_opt: ["no-new-privileges:true"]
    restart: unless-stopped

volumes:
  certs:
  monitor-state:
  keys:
