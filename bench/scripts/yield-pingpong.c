// The hand-off floor of a lockstep pair: two processes hand a turn back and forth through one
// shared word, waiting with sched_yield (as rt/src/wakeup.rs lockstep_wait does in its spin).
// Build and run: gcc -O2 -o /tmp/yield-pingpong bench/scripts/yield-pingpong.c
//                /tmp/yield-pingpong 1 1 200000   (both on CPU 1: a context switch per hand-off)
//                /tmp/yield-pingpong 0 1 200000   (one CPU each: a cache line per hand-off)
#define _GNU_SOURCE
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/mman.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>
static void pin(int cpu) { cpu_set_t s; CPU_ZERO(&s); CPU_SET(cpu, &s); sched_setaffinity(0, sizeof s, &s); }
int main(int argc, char **argv) {
  int a = atoi(argv[1]), b = atoi(argv[2]); long n = atol(argv[3]);
  volatile long *turn = mmap(0, 4096, PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
  *turn = 0;
  struct timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  pid_t p = fork();
  int me = p == 0 ? 1 : 0;
  pin(me ? b : a);
  for (long i = 0; i < n; i++) {
    while ((*turn & 1) != me) sched_yield();
    __atomic_add_fetch(turn, 1, __ATOMIC_SEQ_CST);
  }
  if (p == 0) return 0;
  waitpid(p, 0, 0);
  clock_gettime(CLOCK_MONOTONIC, &t1);
  double s = (t1.tv_sec - t0.tv_sec) + (t1.tv_nsec - t0.tv_nsec) / 1e9;
  printf("cpus %d,%d: %ld round trips in %.3f s: %.2f us per round trip (two hand-offs)\n", a, b, n, s, s / n * 1e6);
  return 0;
}
