# Debian 12 image with shearcell built in Release. Build from the repository root:
#   docker build -f docker/Dockerfile -t shearcell .
#   docker run --rm -v "$PWD/out:/work/out" shearcell simulate examples/standard.json --out /work/out/standard
FROM debian:12
RUN apt-get update -q && apt-get install -y -q --no-install-recommends make && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
# A portable binary: the image may run on another CPU than the one that built it.
RUN make tools CMAKE_ARGS=-DSHEARCELL_NATIVE=OFF && rm -rf /var/lib/apt/lists/*
WORKDIR /work
RUN cp -r /src/examples /work/examples
ENTRYPOINT ["/src/build/client/shearcell"]
CMD ["--help"]
